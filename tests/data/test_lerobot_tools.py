"""Our datasets through LeRobot's own dataset tools, the functions behind ``lerobot-edit-dataset``, then training.

Written by our writers (``refertrack-collect``, ``refertrack-referqa`` with one-question episodes), then LeRobot
0.6.1's ``delete_episodes``, ``split_dataset``, ``merge_datasets``, ``recompute_stats`` and the ``info`` operation,
with no wrapper of ours; the result trains the tiny policy for 2 steps.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_refertrack import schema
from lerobot_refertrack.data.collect import CollectConfig, collect
from lerobot_refertrack.data.referqa import ReferQAConfig, write_referqa
from lerobot_refertrack.data.sources import SynthPedesSource

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "policy"))
from referqa_fixtures import make_synth_pedes  # noqa: E402
from refertrack_testlib import tiny_config  # noqa: E402

K, SIZE = 4, 64
COLUMNS = (schema.CATALOG_BOXES_KEY, schema.CATALOG_VALID_KEY, schema.TARGET_SLOT_KEY, schema.ACTION_KEY)


def _columns(ds) -> dict[str, np.ndarray]:
    """(N, D) numeric columns of a dataset, in frame order, plus the episode index of each frame."""
    cols = ds.hf_dataset.with_format("numpy")
    out = {k: np.asarray(cols[k]).reshape(len(ds), -1) for k in COLUMNS}
    out["episode_index"] = np.asarray(cols["episode_index"]).reshape(-1)
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    pytest.importorskip("lerobot_refertrack.sim.env")
    from lerobot.datasets import LeRobotDataset

    base = tmp_path_factory.mktemp("tools")
    nav, qa = base / "nav", base / "qa"
    cfg = CollectConfig(output=str(nav), num_episodes=3, image_size=SIZE, num_slots=K, workers=1, max_episode_steps=12)
    collect(cfg)
    # 1 or 2 people and no absent one: some episodes are a single question (a single frame)
    qa_cfg = ReferQAConfig(num_slots=K, image_size=SIZE, persons_range=(1, 2), add_negative=False, seed=1)
    write_referqa(SynthPedesSource(make_synth_pedes(base / "sp")), qa, 6, qa_cfg)
    nav_ds, qa_ds = LeRobotDataset("local/nav", root=nav), LeRobotDataset("local/qa", root=qa)
    assert nav_ds.meta.total_episodes >= 2, "the expert kept fewer than 2 of 3 episodes"
    assert 1 in set(np.asarray(qa_ds.meta.episodes["length"]).tolist()), "no one-frame QA episode drawn"
    return base, nav_ds, qa_ds


@pytest.fixture(scope="module")
def edited(written):
    """delete_episodes on the nav data, split on the QA data, merge of the two, recompute_stats of the merge."""
    from lerobot.datasets import delete_episodes, merge_datasets, recompute_stats, split_dataset

    base, nav_ds, qa_ds = written
    kept = delete_episodes(nav_ds, episode_indices=[0], output_dir=base / "nav_clean", repo_id="local/nav_clean")
    splits = split_dataset(qa_ds, splits={"train": 0.5, "val": 0.5}, output_dir=base / "qa_split")
    merged = merge_datasets([kept, splits["train"]], output_repo_id="local/merged", output_dir=base / "merged")
    written_stats = {k: {s: np.asarray(v) for s, v in st.items()} for k, st in merged.meta.stats.items()}
    recomputed = recompute_stats(merged)
    return kept, splits, merged, written_stats, recomputed


def test_delete_episodes_keeps_the_other_episodes_exactly(written, edited):
    _, nav_ds, _ = written
    kept = edited[0]
    src, out = _columns(nav_ds), _columns(kept)
    assert kept.meta.total_episodes == nav_ds.meta.total_episodes - 1
    rest = src["episode_index"] != 0
    for key in COLUMNS:
        np.testing.assert_array_equal(out[key], src[key][rest], err_msg=key)
    assert kept.meta.features[schema.CATALOG_BOXES_KEY]["names"] == schema.catalog_box_names(K)


def test_split_covers_every_frame_once(written, edited):
    _, _, qa_ds = written
    splits = edited[1]
    assert set(splits) == {"train", "val"}
    lengths = [s.meta.total_frames for s in splits.values()]
    assert sum(lengths) == qa_ds.meta.total_frames and min(lengths) > 0
    both = np.concatenate([_columns(splits[s])[schema.CATALOG_BOXES_KEY] for s in ("train", "val")])
    np.testing.assert_array_equal(both, _columns(qa_ds)[schema.CATALOG_BOXES_KEY])


def test_merge_and_recompute_stats(edited):
    kept, splits, merged, written_stats, recomputed = edited
    assert merged.meta.total_episodes == kept.meta.total_episodes + splits["train"].meta.total_episodes
    cols = _columns(merged)
    expected = np.concatenate([_columns(kept)[schema.CATALOG_BOXES_KEY], _columns(splits["train"])[COLUMNS[0]]])
    np.testing.assert_array_equal(cols[schema.CATALOG_BOXES_KEY], expected)
    # stats recomputed from the parquet match the frames, and the ones the merge aggregated from the episodes
    boxes = cols[schema.CATALOG_BOXES_KEY]  # (N, 4K)
    stats = recomputed.meta.stats[schema.CATALOG_BOXES_KEY]
    assert np.asarray(stats["mean"]).shape == (4 * K,)
    np.testing.assert_allclose(stats["mean"], boxes.mean(0), atol=1e-5)
    np.testing.assert_allclose(stats["max"], boxes.max(0), atol=1e-6)
    for key in COLUMNS:
        np.testing.assert_allclose(recomputed.meta.stats[key]["mean"], written_stats[key]["mean"], atol=1e-5)
        np.testing.assert_allclose(recomputed.meta.stats[key]["std"], written_stats[key]["std"], atol=1e-4)


def test_info_operation_lists_the_named_features(edited, capsys):
    from lerobot.scripts.lerobot_edit_dataset import EditDatasetConfig, InfoConfig, handle_info

    merged = edited[2]
    handle_info(EditDatasetConfig(operation=InfoConfig(show_features=True), repo_id="local/merged", root=merged.root))
    out = capsys.readouterr().out
    assert f"Total episode: {merged.meta.total_episodes}" in out
    assert '"slot0.x1"' in out and f'"slot{K - 1}.y2"' in out


def test_tiny_policy_trains_two_steps_on_the_edited_data(edited):
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    merged = edited[2]
    torch.manual_seed(0)
    cfg = tiny_config(num_slots=K, image_size=SIZE, history_len=3)
    cfg.input_features, cfg.output_features = {}, {}  # from the dataset: the flat catalog (4K,)
    ds = LeRobotDataset("local/merged", root=merged.root, delta_timestamps=resolve_delta_timestamps(cfg, merged.meta))
    policy = make_policy(cfg, ds_meta=merged.meta)
    assert cfg.input_features[schema.CATALOG_BOXES_KEY].shape == (4 * K,)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=merged.meta.stats)
    is_qa = np.asarray(ds.hf_dataset.with_format("numpy")[schema.SAMPLE_IS_QA_KEY]).reshape(-1) > 0.5
    rows = [int(np.flatnonzero(~is_qa)[-1]), int(np.flatnonzero(~is_qa)[3]), int(np.flatnonzero(is_qa)[0])]
    batch = pre(torch.utils.data.default_collate([ds[i] for i in rows]))
    assert batch[schema.CATALOG_BOXES_KEY].shape == (3, 3, K, 4)  # (B, H, K, 4) rows again
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    policy.train()
    for _ in range(2):
        loss, logs = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        assert torch.isfinite(loss) and logs["loss_text"] > 0  # the QA row reached the text loss
    assert any(not torch.equal(before[n], p) for n, p in policy.named_parameters())


def test_the_readme_commands_run_through_the_cli(written, monkeypatch):
    """The data README's drop-and-split commands, parsed by ``lerobot-edit-dataset``'s own entry point."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.scripts import lerobot_edit_dataset

    base, nav_ds, _ = written
    drop = [nav_ds.meta.total_episodes - 1]
    for argv in (
        ["--repo_id=local/nav", f"--root={nav_ds.root}", f"--new_root={base / 'cli_clean'}"]
        + ["--operation.type=delete_episodes", f"--operation.episode_indices={json.dumps(drop)}"],
        ["--repo_id=local/nav_clean", f"--root={base / 'cli_clean'}", f"--new_root={base / 'cli_split'}"]
        + ["--operation.type=split", '--operation.splits={"train": 0.5, "val": 0.5}'],
    ):
        monkeypatch.setattr(sys, "argv", ["lerobot-edit-dataset", *argv])
        lerobot_edit_dataset.edit_dataset()
    train = LeRobotDataset("local/nav_clean_train", root=base / "cli_split" / "train")
    val = LeRobotDataset("local/nav_clean_val", root=base / "cli_split" / "val")
    assert train.meta.total_episodes + val.meta.total_episodes == nav_ds.meta.total_episodes - 1
