"""``refertrack-bench sim``: evt_track env steps per second at 128 and 384, one env and a vector env of 2.

Measures the real ``step`` (robot and humans, the RGB and segmentation renders, ground-truth boxes, catalog, metrics),
with episode resets included as they come (and, for the single env, also without them). The render share is the time
inside ``World.render`` (both renders and the box extraction from the segmentation) over the step time without resets.
The single env runs pinned to one CPU core (``--cores 1``, the default), Mesa's llvmpipe threads included; the vector
envs run unpinned.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser


@dataclass(frozen=True)
class SimBenchConfig:
    sizes: tuple[int, ...] = (128, 384)  # camera sides measured
    steps: int = 300  # timed steps per row (after warm-up)
    warmup_steps: int = 20  # untimed steps first (GL warm-up, first reset)
    split: str = "DT"  # the busiest split (up to 8 people)
    action: tuple[float, float, float] = (0.4, 0.0, 0.25)  # constant command: the robot drives a slow circle
    cores: int = 1  # CPU cores the single env is pinned to (0: no pinning)


def _single(size: int, cfg: SimBenchConfig) -> dict:
    from lerobot_refertrack.sim.env import EvtTrackEnv

    env = EvtTrackEnv(task=cfg.split, image_size=size, suite="val")
    world = env.world
    spent = [0.0]
    inner = world.render

    def timed_render(*a, **k):
        t0 = time.perf_counter()
        out = inner(*a, **k)
        spent[0] += time.perf_counter() - t0
        return out

    world.render = timed_render
    act = np.array(cfg.action, np.float32)
    env.reset(seed=0)
    episode, resets = 0, []
    for _ in range(cfg.warmup_steps):
        env.step(act)
    spent[0] = 0.0
    t0 = time.perf_counter()
    for _ in tqdm(range(cfg.steps), desc=f"1 env @ {size}", leave=False):
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            episode += 1
            r0 = time.perf_counter()
            env.reset(seed=episode)
            resets.append(time.perf_counter() - r0)
    total = time.perf_counter() - t0
    env.close()
    return {
        "steps_per_s": cfg.steps / total,
        "steps_per_s_no_reset": cfg.steps / (total - sum(resets)),
        "render_share": spent[0] / (total - sum(resets)),
        "reset_ms": 1000 * float(np.mean(resets)) if resets else float("nan"),
    }


def _vector(size: int, cfg: SimBenchConfig, use_async: bool) -> dict:
    from lerobot_refertrack.sim.config import EvtTrackEnvConfig

    ecfg = EvtTrackEnvConfig(task=cfg.split, image_size=size, freeze_after_end=False)
    vec = ecfg.create_envs(2, use_async_envs=use_async)[ecfg.type][0]
    act = np.tile(np.array(cfg.action, np.float32), (2, 1))
    vec.reset(seed=[0, 1])
    for _ in range(cfg.warmup_steps):
        vec.step(act)
    n = cfg.steps // 2
    t0 = time.perf_counter()
    for _ in tqdm(range(n), desc=f"vec 2 ({'async' if use_async else 'sync'}) @ {size}", leave=False):
        vec.step(act)
    total = time.perf_counter() - t0
    vec.close()
    return {"steps_per_s": 2 * n / total}


def main(argv: list[str] | None = None) -> None:
    ap = ArgumentParser(prog="refertrack-bench sim", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=SimBenchConfig.steps, help="timed steps per row")
    ap.add_argument("--cores", type=int, default=SimBenchConfig.cores, help="pin the single env to N cores (0: off)")
    ap.add_argument("--sizes", default="128,384", help="comma-separated camera sides")
    args = ap.parse_args(argv)
    try:
        sizes = tuple(int(s) for s in args.sizes.split(","))
    except ValueError:
        ap.error(f"--sizes must be comma-separated integers, got {args.sizes!r}")
    if args.steps < 1 or args.cores < 0 or min(sizes) < 64:
        ap.error(f"expected --steps >= 1, --cores >= 0 and --sizes >= 64, got {args.steps}, {args.cores}, {sizes}")
    cfg = SimBenchConfig(steps=args.steps, cores=args.cores, sizes=sizes)
    rows = []
    all_cores = os.sched_getaffinity(0)
    for size in cfg.sizes:
        if cfg.cores > 0:
            os.sched_setaffinity(0, set(sorted(all_cores)[: cfg.cores]))
        one = _single(size, cfg)
        os.sched_setaffinity(0, all_cores)
        pin = f"{cfg.cores} core" if cfg.cores > 0 else "unpinned"
        share = f"{100 * one['render_share']:.0f}%"
        rows.append((f"1 env ({pin})", size, one["steps_per_s"], one["steps_per_s_no_reset"], share, one["reset_ms"]))
        for use_async in (False, True):
            v = _vector(size, cfg, use_async)
            name = f"vector of 2, {'async (2 processes)' if use_async else 'sync (1 process)'}"
            rows.append((name, size, v["steps_per_s"], float("nan"), "", float("nan")))
    print(f"\nevt_track {cfg.split}, {cfg.steps} steps per row, {os.cpu_count()} CPUs visible, MUJOCO_GL="
          f"{os.environ.get('MUJOCO_GL')}")  # fmt: skip
    print("| setup | image | env steps/s | steps/s without resets | render share (of steps) | reset ms |")
    print("|---|---|---|---|---|---|")
    fmt = lambda x, f: "" if np.isnan(x) else f.format(x)  # noqa: E731
    for name, size, sps, sps_nr, share, reset in rows:
        print(f"| {name} | {size} | {sps:.1f} | {fmt(sps_nr, '{:.1f}')} | {share} | {fmt(reset, '{:.0f}')} |")


if __name__ == "__main__":
    main()
