"""The co-training mix: nav + Refer-QA into one LeRobotDataset at a ratio, and the tiny policy trains on it."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_refertrack import schema
from lerobot_refertrack.data.collect import CollectConfig, collect
from lerobot_refertrack.data.mix import MixConfig, draw_episodes, mix
from lerobot_refertrack.data.referqa import ReferQAConfig, write_referqa
from lerobot_refertrack.data.sources import SynthPedesSource

sys.path.insert(0, str(Path(__file__).parent))
from referqa_fixtures import make_synth_pedes  # noqa: E402

K, SIZE = 6, 64


def test_draw_episodes_reaches_the_frame_count():
    lengths = np.array([3, 4, 3, 4])
    rng = np.random.default_rng(0)
    picks = draw_episodes(lengths, 7, rng)
    assert lengths[picks].sum() >= 7 and len(set(picks)) == len(picks)
    picks = draw_episodes(lengths, 30, rng)  # more than there is: repeats
    assert lengths[picks].sum() >= 30 and len(picks) > len(lengths)
    assert draw_episodes(lengths, 0, rng) == []


@pytest.mark.parametrize("label", [schema.FREE_SPACE_KEY, schema.TVBI_BOX_KEY])
def test_a_dataset_from_before_a_label_column_is_refused_with_what_to_do(tmp_path, label):
    from lerobot_refertrack.data.dataset_io import INFO_FILE
    from lerobot_refertrack.data.mix import schema_of

    feats = {k: dict(v, shape=list(v["shape"])) for k, v in schema.dataset_features(K, SIZE).items()}
    del feats[label]
    (tmp_path / INFO_FILE).parent.mkdir(parents=True)
    (tmp_path / INFO_FILE).write_text(json.dumps({"features": feats}))
    with pytest.raises(ValueError, match=f"'{label}' is missing .*collect it again"):
        schema_of(tmp_path)


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    pytest.importorskip("lerobot_refertrack.sim.env")
    base = tmp_path_factory.mktemp("mix")
    nav = base / "nav"
    collect(
        CollectConfig(
            output=str(nav), num_episodes=2, image_size=SIZE, num_slots=K, workers=1, max_episode_steps=20, seed=3
        )
    )
    qa = base / "qa"
    write_referqa(SynthPedesSource(make_synth_pedes(base / "sp")), qa, 6, ReferQAConfig(num_slots=K, image_size=SIZE))
    out = base / "mix"
    summary = mix(MixConfig(nav=str(nav), qa=str(qa), output=str(out), qa_per_nav=0.5))
    return nav, qa, out, summary


def test_mix_holds_both_kinds_at_the_ratio(roots):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    nav, qa, out, summary = roots
    ds = LeRobotDataset("local/mix", root=out)
    is_qa = np.asarray(ds.hf_dataset.with_format("numpy")[schema.SAMPLE_IS_QA_KEY]).reshape(-1)
    assert len(ds) == summary["nav_frames"] + summary["qa_frames"]
    assert int((is_qa == 0).sum()) == summary["nav_frames"] and int((is_qa == 1).sum()) == summary["qa_frames"]
    assert 0.5 <= summary["qa_per_nav"] < 0.5 + 4 / summary["nav_frames"] + 1e-9  # one QA episode of slack
    assert json.loads((out / "meta" / "mix_summary.json").read_text()) == summary
    qa_item = ds[int(np.flatnonzero(is_qa == 1)[0])]
    assert qa_item["task"].startswith("Please find") and not qa_item[schema.ACTION_KEY].any()
    with pytest.raises(FileExistsError, match="overwrite"):
        mix(MixConfig(nav=str(nav), qa=str(qa), output=str(out)))
    other = out.parent / "qa_other"
    write_referqa(SynthPedesSource(out.parent / "sp"), other, 2, ReferQAConfig(num_slots=K + 1, image_size=SIZE))
    with pytest.raises(ValueError, match="must match"):
        mix(MixConfig(nav=str(nav), qa=str(other), output=str(out.parent / "bad")))


def test_tiny_policy_trains_on_the_mix_and_both_losses_move(roots):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig

    torch.manual_seed(0)
    torch.set_num_threads(1)
    _, _, out, _ = roots
    meta = LeRobotDatasetMetadata("local/mix", root=out)
    cfg = RefertrackConfig(
        preset="tiny", device="cpu", num_slots=K, image_size=SIZE, history_len=3, num_waypoints=4, wrong_target_rate=0.0
    )
    ds = LeRobotDataset("local/mix", root=out, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    policy = make_policy(cfg, ds_meta=meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    is_qa = np.asarray(ds.hf_dataset.with_format("numpy")[schema.SAMPLE_IS_QA_KEY]).reshape(-1)
    rows = [int(np.flatnonzero(is_qa == 0)[5]), int(np.flatnonzero(is_qa == 0)[15])]
    rows += [int(i) for i in np.flatnonzero(is_qa == 1)[:2]]
    batch = pre(torch.utils.data.default_collate([ds[i] for i in rows]))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    policy.train()
    logs = []
    for _ in range(12):
        loss, log = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        logs.append(log)
    first, last = logs[0], logs[-1]
    assert first["loss_text"] > 0 and first["loss_waypoint"] > 0
    assert last["loss_waypoint"] < 0.8 * first["loss_waypoint"], (first, last)
    assert last["loss_text"] < 0.8 * first["loss_text"], (first, last)
    assert last["loss_refer"] < first["loss_refer"], (first, last)


def test_mix_with_whole_qa_passes_merges_the_qa_dataset_as_is(roots):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    nav, qa, out, _ = roots
    nav_frames, qa_ds = len(LeRobotDataset("local/nav", root=nav)), LeRobotDataset("local/qa", root=qa)
    out2 = out.parent / "mix_repeated"
    summary = mix(MixConfig(nav=str(nav), qa=str(qa), output=str(out2), qa_per_nav=2.5 * len(qa_ds) / nav_frames))
    assert summary["qa_repeated"] and summary["qa_frames"] >= 2 * len(qa_ds)
    ds = LeRobotDataset("local/mix2", root=out2)
    is_qa = np.asarray(ds.hf_dataset.with_format("numpy")[schema.SAMPLE_IS_QA_KEY]).reshape(-1)
    assert int((is_qa == 1).sum()) == summary["qa_frames"] and len(ds) == nav_frames + summary["qa_frames"]
    # sources in order: nav, QA, QA, the partial pass; the second copy's first frame is the QA dataset's first
    copy2 = ds[nav_frames + len(qa_ds)]
    assert copy2["task"] == qa_ds[0]["task"]
    assert torch.allclose(copy2[schema.IMAGE_KEY], qa_ds[0][schema.IMAGE_KEY], atol=1e-6)


def test_mix_pools_several_qa_roots_in_proportion(roots):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    nav, qa, out, _ = roots
    qa2 = out.parent / "qa_second"
    write_referqa(SynthPedesSource(out.parent / "sp"), qa2, 3, ReferQAConfig(num_slots=K, image_size=SIZE, seed=5))
    len1, len2 = len(LeRobotDataset("local/qa", root=qa)), len(LeRobotDataset("local/qa2", root=qa2))
    nav_frames = len(LeRobotDataset("local/nav", root=nav))
    out3 = out.parent / "mix_pooled"
    summary = mix(
        MixConfig(nav=str(nav), qa=[str(qa), str(qa2)], output=str(out3), qa_per_nav=(len1 + len2) / nav_frames)
    )
    assert summary["qa_roots"] == [str(qa), str(qa2)] and summary["qa_episodes_available"] == 6 + 3
    assert summary["qa_frames"] == len1 + len2 and not summary["qa_repeated"]  # exactly one pass over the pool
    ds = LeRobotDataset("local/mix3", root=out3)
    qa_tasks = sorted(ds[i]["task"] for i in range(nav_frames, len(ds)))
    pool_tasks = [
        LeRobotDataset(f"local/{r.name}", root=r)[i]["task"]
        for r in (qa, qa2)
        for i in range(len1 if r == qa else len2)
    ]
    assert qa_tasks == sorted(pool_tasks)  # every question of both roots, once
    assert not any("mix_pooled_qa" in p.name for p in out.parent.iterdir())  # the pool is staged, then removed
    with pytest.raises(FileNotFoundError, match="missing_qa"):
        mix(MixConfig(nav=str(nav), qa=[str(qa), str(out.parent / "missing_qa")], output=str(out.parent / "bad2")))
    with pytest.raises(ValueError, match="at least one"):
        MixConfig(nav=str(nav), qa=[], output=str(out.parent / "bad3"))
