"""``refertrack-bench cache``: training samples/s with and without the frozen-feature cache, on the CPU.

Paper-class dimensions (384 px frames as AV1 video, H=31, K=20, 8x8 fine and 2x2 coarse grids, 64 instruction
tokens) with a tiny frozen SigLIP + DINOv2 pair (saved to a folder, loaded by path as the real ones are) and the tiny
Qwen3. Both modes run the same policy weights through the same loop: DataLoader -> preprocessor -> forward ->
backward -> AdamW step, the DataLoader's decoding included. ``live`` decodes and encodes H frames per sample;
``cache`` reads the cache dataset of ``refertrack-cache-features`` (built first, its time reported apart).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_refertrack import schema


@dataclasses.dataclass
class CacheBenchConfig:
    image_size: int = 384  # frame side (the paper's)
    num_slots: int = 20  # K (the paper's)
    history_len: int = 32  # frames per window: the paper's H=31 history frames + the current one
    episodes: int = 3  # synthetic episodes written
    frames_per_episode: int = 40  # frames per episode
    batch_size: int = 4  # training batch
    steps: int = 4  # timed training steps per mode
    warmup: int = 1  # untimed steps first
    num_workers: int = 0  # DataLoader workers, both modes
    threads: int = 2  # torch CPU threads
    keep: str | None = None  # keep the datasets under this folder (default: a temp dir, removed)


def write_dataset(root: Path, bc: CacheBenchConfig, seed: int = 0) -> None:
    """Synthetic episodes in the project schema: frames with a coloured bar per valid box on a slowly moving
    background (so AV1 compresses them like camera video, not like noise), K boxes, a target slot, actions."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    feats = schema.dataset_features(bc.num_slots, bc.image_size, use_videos=True)
    ds = LeRobotDataset.create(repo_id="local/bench_cache", fps=10, features=feats, root=root, use_videos=True)
    k, s = bc.num_slots, bc.image_size
    for ep in range(bc.episodes):
        for shift in range(bc.frames_per_episode):
            xy = rng.uniform(0.0, 0.6, size=(k, 2))
            boxes = np.concatenate([xy, xy + rng.uniform(0.1, 0.3, size=(k, 2))], axis=1).astype(np.float32)
            valid = (np.arange(k) < 1 + ep % 5).astype(np.float32)
            boxes *= valid[:, None]
            frame = {
                schema.IMAGE_KEY: _draw(boxes, valid, s, shift),
                schema.STATE_KEY: np.zeros(3, np.float32),
                schema.CATALOG_BOXES_KEY: boxes,
                schema.CATALOG_VALID_KEY: valid,
                schema.CATALOG_TRACK_ID_KEY: np.where(valid > 0, np.arange(k), -1).astype(np.int64),
                schema.TARGET_SLOT_KEY: np.array([0], np.int64),
                schema.TARGET_BOX_KEY: boxes[0],
                schema.TARGET_ATTRS_KEY: np.full(len(schema.ATTRIBUTES), -1, np.int64),
                schema.TVBI_BOX_KEY: boxes[0],
                schema.FREE_SPACE_KEY: np.full(schema.FREE_SPACE_COLUMNS, -1, np.float32),
                schema.SAMPLE_IS_QA_KEY: np.zeros(1, np.float32),
                schema.ACTION_KEY: rng.normal(0, 0.3, size=3).astype(np.float32),
                "task": "follow the person in the red top",
            }
            ds.add_frame(
                {
                    key: v.reshape(feats[key]["shape"]) if key in feats and key != schema.IMAGE_KEY else v
                    for key, v in frame.items()
                }
            )
        ds.save_episode()
    ds.finalize()


def _draw(boxes: np.ndarray, valid: np.ndarray, size: int, shift: int) -> np.ndarray:
    """(size, size, 3) uint8: a horizontal gradient moving with ``shift``, one coloured bar per valid box."""
    x = (np.arange(size) + 4 * shift) % size
    img = np.repeat(np.repeat((x * 200 // size).astype(np.uint8)[None, :, None], size, 0), 3, 2)
    for j in np.flatnonzero(valid):
        c0, r0, c1, r1 = (boxes[j] * size).astype(int)
        img[r0:r1, c0:c1] = ((37 * j) % 255, (91 * j) % 255, (151 * j) % 255)
    return img


def save_tiny_encoders(root: Path, image_size: int) -> tuple[str, str]:
    """The tiny preset's SigLIP and DINOv2 (RefertrackConfig's tiny_vit_* fields) at ``image_size``, saved by path."""
    from transformers import Dinov2Config, Dinov2Model, SiglipVisionConfig, SiglipVisionModel

    from lerobot_refertrack.policy import RefertrackConfig

    t = RefertrackConfig(preset="tiny")
    common = dict(num_hidden_layers=t.tiny_vit_layers, num_attention_heads=t.tiny_vit_heads, image_size=image_size)
    common["patch_size"] = t.tiny_vit_patch_size
    w_s, w_d = t.tiny_vit_hidden_size, t.tiny_dino_hidden_size
    SiglipVisionModel(SiglipVisionConfig(hidden_size=w_s, intermediate_size=2 * w_s, **common)).save_pretrained(
        root / "siglip"
    )
    Dinov2Model(Dinov2Config(hidden_size=w_d, intermediate_size=2 * w_d, **common)).save_pretrained(root / "dino")
    return str(root / "siglip"), str(root / "dino")


def policy_config(bc: CacheBenchConfig, siglip: str, dino: str, features: dict):
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_refertrack.policy import RefertrackConfig

    cfg = RefertrackConfig(
        preset="tiny",
        device="cpu",
        image_size=bc.image_size,
        num_slots=bc.num_slots,
        history_len=bc.history_len,
        max_instruction_tokens=64,
        vision_backbone="hf",
        siglip_name_or_path=siglip,
        dino_name_or_path=dino,
        freeze_vision_encoders=True,
        catalog_appearance="none",
        aux_attribute_loss_weight=0.0,
        refer_readout="token",
        wrong_target_rate=0.0,
    )
    pf = dataset_to_policy_features(features)
    cfg.output_features = {schema.ACTION_KEY: pf.pop(schema.ACTION_KEY)}
    cfg.input_features = pf
    return cfg


def time_training(policy, cfg, root: Path, bc: CacheBenchConfig, label: str) -> dict:
    """samples/s of DataLoader + preprocessor + forward + backward + AdamW over ``bc.steps`` steps (after warm-up)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_refertrack.policy import make_refertrack_pre_post_processors

    meta = LeRobotDataset("local/bench_cache", root=root).meta
    ds = LeRobotDataset(
        "local/bench_cache", root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta), video_backend="pyav"
    )
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=bc.batch_size,
        shuffle=True,
        num_workers=bc.num_workers,
        generator=torch.Generator().manual_seed(0),
    )
    pre = make_refertrack_pre_post_processors(cfg)[0]
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()
    it = iter(loader)
    t0, n = 0.0, 0
    for i in tqdm(range(bc.warmup + bc.steps), desc=f"training ({label})"):
        if i == bc.warmup:
            t0 = time.perf_counter()
        batch = next(it, None)
        if batch is None:
            it = iter(loader)
            batch = next(it)
        loss, _ = policy.forward(pre(batch))
        loss.backward()
        opt.step()
        opt.zero_grad()
        n += bc.batch_size if i >= bc.warmup else 0
    wall = time.perf_counter() - t0
    return {"mode": label, "samples": n, "wall_s": wall, "samples_per_s": n / wall}


def run(bc: CacheBenchConfig, base: Path) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_refertrack.cache_features import CacheConfig, cache_features
    from lerobot_refertrack.policy import RefertrackPolicy

    src, out = base / "frames", base / "features_ds"
    t = time.perf_counter()
    write_dataset(src, bc)
    write_s = time.perf_counter() - t
    siglip, dino = save_tiny_encoders(base / "encoders", bc.image_size)
    cfg = policy_config(bc, siglip, dino, LeRobotDataset("local/bench_cache", root=src).meta.features)
    summary = cache_features(CacheConfig(str(src), str(out), cfg, batch_size=16, num_workers=bc.num_workers))
    cached_cfg = dataclasses.replace(cfg, feature_cache=str(out / "features"))
    torch.manual_seed(0)
    policy = RefertrackPolicy(cfg)
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    live = time_training(policy, cfg, src, bc, "live")
    policy.load_state_dict(state)  # the same weights for the second mode
    cached = time_training(policy, cached_cfg, out, bc, "cache")
    return {
        "live": live,
        "cache": cached,
        "ratio": cached["samples_per_s"] / live["samples_per_s"],
        "cache_build_s": summary["seconds"],
        "cache_frames": summary["num_frames"],
        "write_s": write_s,
        "sequence_tokens": policy.layout.length + 3,
    }


def main(argv: list[str] | None = None) -> None:
    d = CacheBenchConfig()
    p = argparse.ArgumentParser(prog="refertrack-bench cache", description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--episodes", type=int, default=d.episodes)
    p.add_argument("--frames-per-episode", type=int, default=d.frames_per_episode)
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--history-len", type=int, default=d.history_len)
    p.add_argument("--num-slots", type=int, default=d.num_slots)
    p.add_argument("--num-workers", type=int, default=d.num_workers)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--keep", default=None, help="keep the datasets in this folder")
    a = p.parse_args(argv)
    for name in ("steps", "batch_size", "episodes", "frames_per_episode", "history_len", "num_slots", "threads"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.image_size < 32 or a.num_workers < 0:
        p.error(f"--image-size must be >= 32 and --num-workers >= 0, got {a.image_size} / {a.num_workers}")
    bc = CacheBenchConfig(
        a.image_size, a.num_slots, a.history_len, a.episodes, a.frames_per_episode, a.batch_size, a.steps
    )
    bc = dataclasses.replace(bc, num_workers=a.num_workers, threads=a.threads, keep=a.keep)
    torch.set_num_threads(bc.threads)
    base = Path(bc.keep) if bc.keep else Path(tempfile.mkdtemp(prefix="refertrack_bench_cache_"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        r = run(bc, base)
    finally:
        if not bc.keep:
            shutil.rmtree(base, ignore_errors=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}")
    print(
        f"{bc.image_size} px, H={bc.history_len}, K={bc.num_slots}, {r['sequence_tokens']} tokens, batch "
        f"{bc.batch_size}, tiny SigLIP+DINOv2 (frozen) + tiny Qwen3, {bc.num_workers} loader workers, "
        f"{bc.threads} threads"
    )
    print("\n| training | samples | wall s | samples/s |\n|---|---|---|---|")
    for m in ("live", "cache"):
        x = r[m]
        print(f"| {m} | {x['samples']} | {x['wall_s']:.1f} | {x['samples_per_s']:.2f} |")
    print(f"\ncache / live: {r['ratio']:.1f}x")
    print(f"building the cache: {r['cache_frames']} frames in {r['cache_build_s']:.1f} s (once)")


if __name__ == "__main__":
    main()
