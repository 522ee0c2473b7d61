"""``refertrack-bench data``: collection samples/s with 1 and 2 workers, and training-loader samples/s.

Collection: the real ``refertrack-collect`` path (simulate with the oracle and the detector model, write the
LeRobotDataset with AV1 video, merge the chunks), end to end, samples = simulated frames, kept or not.
Loader: the tiny policy's ``delta_timestamps`` (H history frames per sample, M action steps) on the collected dataset,
through a torch ``DataLoader`` (video decoding included), with 0 and 2 loader workers.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import torch

from lerobot_refertrack.cli import ArgumentParser


@dataclasses.dataclass
class DataBenchConfig:
    episodes: int = 6  # episodes per collection run
    max_steps: int = 100  # steps per episode (the env cap for this bench)
    image_size: int = 128  # frame side (the CPU setup)
    num_slots: int = 8  # K (the tiny preset's)
    workers: tuple[int, ...] = (1, 2)  # collection worker counts compared
    batch_size: int = 8  # loader batch
    batches: int = 20  # timed loader batches
    loader_workers: tuple[int, ...] = (0, 2)  # DataLoader num_workers compared
    keep: str | None = None  # keep the collected datasets under this folder (default: a temp dir, removed)


def bench_collect(cfg: DataBenchConfig, base: Path) -> list[dict]:
    from lerobot_refertrack.data.collect import CollectConfig, collect

    rows = []
    for w in cfg.workers:
        out = base / f"nav_w{w}"
        t0 = time.perf_counter()
        totals = collect(
            CollectConfig(
                output=str(out),
                num_episodes=cfg.episodes,
                image_size=cfg.image_size,
                num_slots=cfg.num_slots,
                workers=w,
                chunk_episodes=cfg.episodes,
                max_episode_steps=cfg.max_steps,
                keep_failed=True,
            )
        )
        wall = time.perf_counter() - t0
        frames = totals["samples"] + _failed_frames(out)
        rows.append({"workers": w, "episodes": totals["episodes"], "frames": frames, "wall_s": wall, "root": out})
    return rows


def _failed_frames(out: Path) -> int:
    failed = out.parent / f"{out.name}_failed"
    if not failed.exists():
        return 0
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    return int(LeRobotDatasetMetadata("local/failed", root=failed).total_frames)


def bench_loader(cfg: DataBenchConfig, root: Path) -> list[dict]:
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig

    policy_cfg = RefertrackConfig(preset="tiny", device="cpu", num_slots=cfg.num_slots, image_size=cfg.image_size)
    meta = LeRobotDatasetMetadata("local/bench", root=root)
    delta = resolve_delta_timestamps(policy_cfg, meta)
    ds = LeRobotDataset("local/bench", root=root, delta_timestamps=delta, video_backend="pyav")
    rows = []
    for nw in cfg.loader_workers:
        loader = torch.utils.data.DataLoader(
            ds, batch_size=cfg.batch_size, shuffle=True, num_workers=nw, generator=torch.Generator().manual_seed(0)
        )
        it = iter(loader)
        next(it)  # warm-up (worker start, first decode)
        t0 = time.perf_counter()
        n = 0
        for _ in range(cfg.batches):
            batch = next(it, None)
            if batch is None:
                it = iter(loader)
                batch = next(it)
            n += int(batch["action"].shape[0])
        wall = time.perf_counter() - t0
        rows.append({"num_workers": nw, "samples": n, "wall_s": wall, "history": policy_cfg.history_len})
    return rows


def main(argv: list[str] | None = None) -> None:
    d = DataBenchConfig()
    p = ArgumentParser(prog="refertrack-bench data", description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=d.episodes)
    p.add_argument("--max_steps", type=int, default=d.max_steps)
    p.add_argument("--image_size", type=int, default=d.image_size)
    p.add_argument("--batches", type=int, default=d.batches)
    p.add_argument("--keep", default=None, help="keep the collected datasets in this folder")
    a = p.parse_args(argv)
    if min(a.episodes, a.max_steps, a.batches) < 1 or a.image_size < 64:
        p.error(
            "expected --episodes, --max_steps, --batches >= 1 and --image_size >= 64, got "
            f"{a.episodes}, {a.max_steps}, {a.batches}, {a.image_size}"
        )
    cfg = DataBenchConfig(
        episodes=a.episodes, max_steps=a.max_steps, image_size=a.image_size, batches=a.batches, keep=a.keep
    )
    torch.set_num_threads(1)
    base = Path(cfg.keep) if cfg.keep else Path(tempfile.mkdtemp(prefix="refertrack_bench_data_"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        col = bench_collect(cfg, base)
        load = bench_loader(cfg, col[0]["root"])
    finally:
        if not cfg.keep:
            shutil.rmtree(base, ignore_errors=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}")
    print(
        f"collection: {cfg.episodes} episodes x <= {cfg.max_steps} steps, {cfg.image_size} px, oracle + detector model"
    )
    print("\n| collection workers | frames | wall s | samples/s | vs 1 worker |\n|---|---|---|---|---|")
    base_rate = col[0]["frames"] / col[0]["wall_s"]
    for r in col:
        rate = r["frames"] / r["wall_s"]
        print(f"| {r['workers']} | {r['frames']} | {r['wall_s']:.1f} | {rate:.1f} | {rate / base_rate:.2f}x |")
    print(f"\ntraining loader: tiny preset, H={load[0]['history']} frames per sample, batch {cfg.batch_size}")
    print("\n| loader workers | samples | wall s | samples/s |\n|---|---|---|---|")
    for r in load:
        print(f"| {r['num_workers']} | {r['samples']} | {r['wall_s']:.1f} | {r['samples'] / r['wall_s']:.1f} |")


if __name__ == "__main__":
    main()
