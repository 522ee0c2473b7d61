"""refertrack-cache-features: the cache dataset gives the identical loss on the same batch, resumes, refuses a
mismatched policy, and lerobot-train trains on it (bf16 autocast, checkpointing) into a deployable checkpoint."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.processor import PolicyProcessorPipeline
from torch.utils.data import default_collate

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent / "policy"))
from refertrack_testlib import by_path_config, save_base_models  # noqa: E402
from schema_dataset import make_schema_dataset  # noqa: E402

from lerobot_refertrack import schema  # noqa: E402
from lerobot_refertrack.cache_features import CacheConfig, cache_features, main  # noqa: E402
from lerobot_refertrack.policy import RefertrackPolicy, make_refertrack_pre_post_processors  # noqa: E402
from lerobot_refertrack.policy.configuration_refertrack import FEATURE_ROW_KEY  # noqa: E402
from lerobot_refertrack.policy.feature_cache import FEATURES_DIR, FINE_FILE, META_FILE  # noqa: E402

K, H, M, IMG = 4, 4, 4, 32
TRAIN_BIN = Path(sys.executable).parent / "lerobot-train"


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cache")
    src = tmp / "src"
    make_schema_dataset(src, num_episodes=3, frames_per_episode=9, num_slots=K, image_size=IMG, qa_every=3)
    save_base_models(tmp / "base", image_size=IMG)
    cfg = by_path_config(
        tmp / "base", num_slots=K, history_len=H, num_waypoints=M, refer_readout="token", max_instruction_tokens=40
    )
    out = tmp / "cache"
    summary = cache_features(CacheConfig(str(src), str(out), cfg, batch_size=5, num_workers=0))
    return tmp, src, out, cfg, summary


def _batch(root: Path, cfg, indices: list[int]) -> dict:
    meta = LeRobotDataset("local/x", root=root).meta
    ds = LeRobotDataset(
        "local/x", root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta), video_backend="pyav"
    )
    return default_collate([ds[i] for i in indices])


def test_cache_has_every_frame_and_no_video(setup):
    _, src, out, cfg, summary = setup
    n = LeRobotDataset("local/x", root=src).meta.total_frames
    assert summary["num_frames"] == n and summary["encoded_now"] == n
    meta = json.loads((out / FEATURES_DIR / META_FILE).read_text())
    assert meta["done"] == n
    info = json.loads((out / "meta" / "info.json").read_text())
    assert schema.IMAGE_KEY not in info["features"] and FEATURE_ROW_KEY in info["features"]
    assert not (out / "videos").exists()
    fine = np.load(out / FEATURES_DIR / FINE_FILE, mmap_mode="r")
    assert fine.shape == (n, cfg.fine_grid**2, 32 + 16) and np.isfinite(fine).all() and np.abs(fine).sum(-1).min() > 0


def test_identical_loss_on_the_same_batch(setup):
    _, src, out, cfg, _ = setup
    torch.manual_seed(0)
    policy = RefertrackPolicy(cfg).train()
    cached_cfg = dataclasses.replace(cfg, feature_cache=str(out / FEATURES_DIR))
    indices = [0, 2, 7, 12, 20]  # episode starts (padded windows), middles, a Refer-QA row
    live = make_refertrack_pre_post_processors(cfg)[0](_batch(src, cfg, indices))
    cached = make_refertrack_pre_post_processors(cached_cfg)[0](_batch(out, cfg, indices))
    assert schema.IMAGE_KEY not in cached and "observation.features.fine" in cached
    assert cached["observation.features.coarse"].shape[:3] == (len(indices), H, cfg.coarse_grid**2)
    loss_live, logs_live = policy.forward(live)
    loss_cached, logs_cached = policy.forward(cached)
    assert loss_live.item() == loss_cached.item()
    assert logs_live == logs_cached


def test_resume_recomputes_only_the_missing_rows(setup):
    _, src, out, cfg, _ = setup
    fdir = out / FEATURES_DIR
    full = np.load(fdir / FINE_FILE).copy()
    meta = json.loads((fdir / META_FILE).read_text())
    mm = np.load(fdir / FINE_FILE, mmap_mode="r+")
    mm[10:] = 0.0  # as if interrupted after 10 frames
    mm.flush()
    del mm
    (fdir / META_FILE).write_text(json.dumps({**meta, "done": 10}))
    summary = cache_features(CacheConfig(str(src), str(out), cfg, batch_size=5, num_workers=0))
    assert summary["encoded_now"] == meta["num_frames"] - 10
    np.testing.assert_array_equal(np.load(fdir / FINE_FILE), full)


def test_mismatched_policy_and_incomplete_cache_are_refused(setup):
    tmp, src, out, cfg, _ = setup
    other = dataclasses.replace(cfg, fine_grid=2, coarse_grid=1)
    with pytest.raises(ValueError, match="other settings"):
        cache_features(CacheConfig(str(src), str(out), other, batch_size=5, num_workers=0))
    padded = dataclasses.replace(cfg, frame_padding="center" if cfg.frame_padding == "corner" else "corner")
    with pytest.raises(ValueError, match="other settings"):  # how frames are padded changes the features too
        cache_features(CacheConfig(str(src), str(out), padded, batch_size=5, num_workers=0))
    step_cfg = dataclasses.replace(other, feature_cache=str(out / FEATURES_DIR))
    pre = make_refertrack_pre_post_processors(step_cfg)[0]
    with pytest.raises(ValueError, match="fine_grid"):
        pre(_batch(out, cfg, [3]))
    (tmp / "notcache").mkdir()
    with pytest.raises(FileExistsError, match="not a feature cache"):
        cache_features(CacheConfig(str(src), str(tmp / "notcache"), cfg, batch_size=5, num_workers=0))
    with pytest.raises(ValueError, match="frozen"):
        dataclasses.replace(cfg, freeze_vision_encoders=False, feature_cache="x")


def test_cli_bad_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--dataset-root", str(tmp_path), "--output", str(tmp_path / "o"), "--policy.no_such_field=1"])
    assert e.value.code == 2 and "no_such_field" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--dataset-root", str(tmp_path), "--output", str(tmp_path / "o"), "--batch-size", "0"])
    assert e.value.code == 2


def test_cli_builds_from_a_train_config_with_overrides(setup, tmp_path, capsys):
    tmp, src, _, cfg, _ = setup
    base = tmp / "base"
    conf = tmp_path / "train.json"
    conf.write_text(json.dumps({"policy": {"type": "refertrack", "preset": "tiny", "vision_backbone": "hf"}}))
    over = dict(
        num_slots=K, history_len=H, image_size=IMG, fine_grid=4, catalog_appearance="none", aux_attribute_loss_weight=0
    )
    over |= dict(freeze_vision_encoders="true", siglip_name_or_path=base / "siglip", dino_name_or_path=base / "dino")
    out = tmp_path / "cli_cache"
    args = ["--dataset-root", str(src), "--output", str(out), "--config-path", str(conf), "--num-workers", "0"]
    main(args + [f"--policy.{k}={v}" for k, v in over.items()])
    summary = json.loads(capsys.readouterr().out)
    assert summary["num_frames"] == summary["encoded_now"] > 0
    # the same config gives the same features; not bit for bit, as a busy CPU changes torch's reduction order (3
    # elements in 16,128 differed by 3e-8 when an evaluation ran beside the test), while another config differs by O(1)
    np.testing.assert_allclose(
        np.load(out / FEATURES_DIR / FINE_FILE), np.load(tmp / "cache" / FEATURES_DIR / FINE_FILE), rtol=0, atol=1e-6
    )


def test_lerobot_train_on_the_cache_bf16_checkpointed(setup):
    """lerobot-train reads the cache (no frames), with --policy.dtype=bfloat16 and gradient checkpointing; the
    checkpoint takes live frames at inference."""
    tmp, src, _, cfg, _ = setup
    bf16 = dataclasses.replace(cfg, dtype="bfloat16")
    cache = tmp / "cache_bf16"
    cache_features(CacheConfig(str(src), str(cache), bf16, batch_size=8, num_workers=0))
    base = tmp / "base"
    args = [
        "--policy.type=refertrack",
        "--policy.preset=tiny",
        f"--policy.num_slots={K}",
        f"--policy.history_len={H}",
        f"--policy.num_waypoints={M}",
        f"--policy.image_size={IMG}",
        "--policy.fine_grid=4",
        "--policy.vision_backbone=hf",
        f"--policy.llm_name_or_path={base / 'llm'}",
        f"--policy.siglip_name_or_path={base / 'siglip'}",
        f"--policy.dino_name_or_path={base / 'dino'}",
        "--policy.freeze_vision_encoders=true",
        "--policy.catalog_appearance=none",
        "--policy.aux_attribute_loss_weight=0",
        "--policy.refer_readout=token",
        "--policy.dtype=bfloat16",
        "--policy.gradient_checkpointing=true",
        f"--policy.feature_cache={cache / FEATURES_DIR}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/refertrack_cache",
        f"--dataset.root={cache}",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        f"--output_dir={tmp / 'run'}",
        "--wandb.enable=false",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([str(TRAIN_BIN), *args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ckpt = tmp / "run" / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert saved["dtype"] == "bfloat16" and saved["gradient_checkpointing"] is True
    assert schema.IMAGE_KEY in saved["input_features"] and FEATURE_ROW_KEY not in saved["input_features"]
    policy = RefertrackPolicy.from_pretrained(ckpt)
    pre = PolicyProcessorPipeline.from_pretrained(ckpt, "policy_preprocessor.json")
    assert any(type(st).__name__ == "FeatureCacheProcessorStep" for st in pre.steps)  # passes live frames through
    policy.reset()
    frame = LeRobotDataset("local/x", root=src, video_backend="pyav")[5]  # one live frame, the dataset's layout
    obs = {
        k: frame[k] for k in (schema.IMAGE_KEY, schema.STATE_KEY, schema.CATALOG_BOXES_KEY, schema.CATALOG_VALID_KEY)
    }
    act = policy.select_action(pre({**obs, schema.TASK_KEY: frame[schema.TASK_KEY]}))
    assert act.shape == (1, 3) and torch.isfinite(act).all()
