"""The README pictures: ``python -m lerobot_refertrack.sim.pictures --out docs/img``.

Writes, as PNG:
- ``sim_{STT,DT,AT}.png``: the 384 camera frame of a val-suite episode of each split, beside its top-down map (the
  frame where a scripted follower sees the most people within the first steps), with the instruction as the caption;
- ``sim_{STT,DT,AT}_128.png``: the same frame at 128 (the CPU setups' resolution), enlarged for viewing;
- ``sim_lineup_{384,128}.png``: people with different attributes side by side at 2.2 m, to check what is visible.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from lerobot_refertrack.cli import ArgumentParser
from lerobot_refertrack.sim.env import EvtTrackEnv
from lerobot_refertrack.sim.humans import HAIR_COLORS, SKIN_TONES, body_geometry
from lerobot_refertrack.sim.scene import Scene, rasterize, wrap_angle
from lerobot_refertrack.sim.world import World

LINEUP: tuple[dict[str, str], ...] = (
    {"top_color": "red", "top_kind": "t-shirt", "bottom_color": "blue", "bottom_kind": "pants", "headwear": "cap",
     "bag": "none", "build": "average", "height": "average"},
    {"top_color": "white", "top_kind": "jacket", "bottom_color": "black", "bottom_kind": "skirt", "headwear": "none",
     "bag": "shoulder bag", "build": "slim", "height": "short"},
    {"top_color": "green", "top_kind": "long-sleeve top", "bottom_color": "gray", "bottom_kind": "shorts",
     "headwear": "hat", "bag": "backpack", "build": "broad", "height": "tall"},
    {"top_color": "yellow", "top_kind": "jacket", "bottom_color": "brown", "bottom_kind": "pants", "headwear": "none",
     "bag": "backpack", "build": "average", "height": "average"},
    {"top_color": "purple", "top_kind": "t-shirt", "bottom_color": "orange", "bottom_kind": "shorts",
     "headwear": "cap", "bag": "shoulder bag", "build": "slim", "height": "tall"},
)  # fmt: skip


def _follower(env: EvtTrackEnv) -> np.ndarray:
    s = env.sim_state()
    v = s.target.position - s.robot.position
    bearing = wrap_angle(np.arctan2(v[1], v[0]) - s.robot.yaw)
    vx = float(np.clip(2.0 * (np.hypot(*v) - 1.8), -0.5, 1.5)) * max(0.0, float(np.cos(bearing)))
    return np.array([vx, 0.0, float(np.clip(2.5 * bearing, -1.5, 1.5))], np.float32)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((28, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text[:110], (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    return np.concatenate([img, bar], axis=0)


def _save(path: Path, rgb: np.ndarray) -> None:
    cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))
    print(f"wrote {path} {rgb.shape[1]}x{rgb.shape[0]}")


def split_frames(split: str, suite_index: int, steps: int) -> tuple[int, str]:
    """The step (within ``steps``) where the follower sees the most people in suite episode ``suite_index``."""
    env = EvtTrackEnv(task=split, image_size=128, suite="val")
    try:
        env.reset(seed=suite_index)
        best, best_t = -1, 0
        for t in range(steps):
            det = env.sim_state().detections
            score = len(det.ids) + (2 if det.target_index is not None else 0)
            if score > best:
                best, best_t = score, t
            env.step(_follower(env))
        return best_t, env.task_description
    finally:
        env.close()


def render_split(split: str, suite_index: int, at_step: int, size: int) -> np.ndarray:
    env = EvtTrackEnv(task=split, image_size=size, suite="val")
    try:
        env.reset(seed=suite_index)
        for _ in range(at_step):
            env.step(_follower(env))
        return env.render()
    finally:
        env.close()


def lineup(size: int) -> np.ndarray:
    """People of ``LINEUP`` standing in a row 2.2 m ahead of the camera, seen from the front and the back."""
    world = World(size, max_humans=len(LINEUP))
    try:
        grid = rasterize([], 12.0, 12.0, 0.1)
        scene = Scene(12.0, 12.0, (), (), (), (), grid, ~grid.occupied)
        world.load_scene(scene, np.random.default_rng(0))
        for i, attrs in enumerate(LINEUP):
            geom = body_geometry(
                attrs, SKIN_TONES[i % len(SKIN_TONES)], HAIR_COLORS[i % len(HAIR_COLORS)], (0.2, 0.3, 0.5)
            )
            world.dress(i, i, geom)
        views = []
        for facing in (np.pi, 0.0):  # towards the camera, then away from it
            for i in range(len(LINEUP)):
                y = (i - (len(LINEUP) - 1) / 2) * 0.85
                world.set_person_pose(i, np.array([6.0 + 2.2, 6.0 + y]), facing, np.array([0.2, -0.2, -0.15, 0.15]))
            world.set_robot_pose(np.array([6.0, 6.0]), 0.0)
            rgb, _ = world.render(target_id=0, min_visible_px=1)
            views.append(rgb.copy())
        return np.concatenate(views, axis=1)
    finally:
        world.close()


def main(argv: list[str] | None = None) -> None:
    ap = ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img"), help="output folder")
    ap.add_argument("--steps", type=int, default=60, help="search this many steps for a frame with many people")
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error(f"--steps must be >= 1, got {args.steps}")
    args.out.mkdir(parents=True, exist_ok=True)
    for split, index in (("STT", 0), ("DT", 1), ("AT", 3)):
        t, text = split_frames(split, index, args.steps)
        _save(args.out / f"sim_{split}.png", _caption(render_split(split, index, t, 384), f"{split}: {text}"))
        small = render_split(split, index, t, 128)
        small = cv2.resize(small, (small.shape[1] * 3, small.shape[0] * 3), interpolation=cv2.INTER_NEAREST)
        _save(args.out / f"sim_{split}_128.png", _caption(small, f"{split} at 128x128 (shown 3x): {text}"))
    for size in (384, 128):
        img = lineup(size)
        if size == 128:
            img = cv2.resize(img, (img.shape[1] * 3, img.shape[0] * 3), interpolation=cv2.INTER_NEAREST)
        _save(args.out / f"sim_lineup_{size}.png", _caption(img, f"attributes at {size}x{size}: front, then back"))


if __name__ == "__main__":
    main()
