"""``refertrack-train-detector``: a small person detector for the simulator's pixels (YOLO11n from its yaml, on a CPU).

HOG finds almost no one in ``evt_track`` renders (``refertrack-bench detector``), so the simulated robot, which gets
only pixels in LeRobot's loops and over the server, needs a detector trained on renders. Two resumable stages:

1. ``render``: the oracle expert drives training-seed episodes (disjoint from the val suites) of all splits; every
   ``--stride``-th frame is written with its exact person boxes from the segmentation (YOLO txt labels). Episodes
   already on disk are skipped, so an interrupted render resumes.
2. ``train``: ultralytics trains ``yolo11n.yaml`` from scratch (no download) on those frames; it shows its own progress
   bar, and ``--resume`` continues from ``last.pt``. The best weights are copied to ``--weights-out``.

    python -m lerobot_refertrack.perception.train_detector render --data outputs/det_data --episodes 120
    python -m lerobot_refertrack.perception.train_detector train --data outputs/det_data --epochs 20
    refertrack-bench detector --detector yolo:outputs/det_train/weights/best.pt
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

SPLITS = ("STT", "DT", "AT")
VAL_EVERY = 10  # every 10th rendered episode goes to the detector's own val set


def label_lines(boxes_px: np.ndarray, visible_px: np.ndarray, size: int, min_height_px: float, min_visible_px: int):
    """YOLO label lines ``0 cx cy w h`` (normalized) of the people worth detecting in one frame."""
    lines = []
    for (x1, y1, x2, y2), vis in zip(boxes_px, visible_px):
        if y2 - y1 < min_height_px or vis < min_visible_px:
            continue
        cx, cy, w, h = (x1 + x2) / 2 / size, (y1 + y2) / 2 / size, (x2 - x1) / size, (y2 - y1) / size
        lines.append(f"0 {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}")
    return lines


def render(data: Path, episodes: int, stride: int, image_size: int, max_steps: int, seed_start: int) -> None:
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.expert.oracle import OracleExpert
    from lerobot_refertrack.sim import GYM_NAMESPACE
    from lerobot_refertrack.sim.episodes import train_seeds

    for part in ("train", "val"):
        (data / "images" / part).mkdir(parents=True, exist_ok=True)
        (data / "labels" / part).mkdir(parents=True, exist_ok=True)
    envs = {
        s: gym.make(f"{GYM_NAMESPACE}/{s}", image_size=image_size, render_mode=None, max_steps=max_steps)
        for s in SPLITS
    }
    expert = OracleExpert()
    rng = np.random.default_rng(seed_start)
    try:
        for i, seed in enumerate(tqdm(train_seeds(episodes, seed_start), desc="render", unit="ep")):
            part = "val" if i % VAL_EVERY == VAL_EVERY - 1 else "train"
            done_marker = data / "labels" / part / f".done_{seed}"
            if done_marker.exists():
                continue  # resumed: this episode is on disk
            env = envs[SPLITS[i % len(SPLITS)]]
            obs, _ = env.reset(seed=seed)
            expert.reset()
            t, done = 0, False
            while not done:
                if t % stride == 0:
                    gt = env.unwrapped.detections
                    lines = label_lines(gt.boxes_px, gt.visible_px, image_size, 0.04 * image_size, 20)
                    stem = f"s{seed}_t{t:03d}"
                    cv2.imwrite(str(data / "images" / part / f"{stem}.png"), obs["pixels"]["front"][..., ::-1])
                    (data / "labels" / part / f"{stem}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
                cmd = expert.act(env.unwrapped.sim_state())
                if rng.uniform() < 0.2:  # a perturbed heading now and then: views the expert alone would not give
                    cmd = cmd + np.array([0.0, 0.0, rng.normal(0.0, 0.8)])
                obs, _, term, trunc, _ = env.step(cmd)
                done = bool(term or trunc)
                t += 1
            done_marker.touch()
    finally:
        for env in envs.values():
            env.close()
    (data / "data.yaml").write_text(
        f"path: {data.resolve()}\ntrain: images/train\nval: images/val\nnames:\n  0: person\n"
    )


def train(
    data: Path, out: Path, epochs: int, image_size: int, batch: int, workers: int, resume: bool, weights_out: Path
):
    from lerobot_refertrack.perception.yolo import _offline_ultralytics

    ul = _offline_ultralytics()
    last = out / "weights" / "last.pt"
    if resume and last.is_file():
        model = ul.YOLO(str(last))
        model.train(resume=True)
    else:
        model = ul.YOLO("yolo11n.yaml")  # from its config: random weights, nothing downloaded
        model.train(
            data=str(data / "data.yaml"),
            epochs=epochs,
            imgsz=image_size,
            batch=batch,
            workers=workers,
            device="cpu",
            project=str(out.parent.resolve()),
            name=out.name,
            exist_ok=True,
            pretrained=False,
            amp=False,
            plots=False,
            single_cls=True,
            mosaic=1.0,
            close_mosaic=max(1, epochs // 5),
            patience=epochs,
            verbose=False,
        )
    best = out / "weights" / "best.pt"
    if best.is_file():
        weights_out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(best, weights_out)
        print(f"best weights: {weights_out} ({weights_out.stat().st_size / 1e6:.1f} MB)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="refertrack-train-detector", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="stage", required=True)
    r = sub.add_parser("render", help="write training-seed renders with their person boxes (YOLO format)")
    r.add_argument("--data", type=Path, required=True)
    r.add_argument("--episodes", type=int, default=120)
    r.add_argument("--stride", type=int, default=6, help="keep every n-th frame")
    r.add_argument("--image-size", type=int, default=128)
    r.add_argument("--max-steps", type=int, default=150)
    r.add_argument("--seed-start", type=int, default=50_000, help="first training seed (disjoint from collection)")
    t = sub.add_parser("train", help="train yolo11n.yaml on the renders (CPU)")
    t.add_argument("--data", type=Path, required=True)
    t.add_argument("--out", type=Path, default=Path("outputs/det_train"))
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--image-size", type=int, default=128)
    t.add_argument("--batch", type=int, default=32)
    t.add_argument("--workers", type=int, default=1)
    t.add_argument("--resume", action="store_true", help="continue from <out>/weights/last.pt")
    t.add_argument("--weights-out", type=Path, default=Path("outputs/det_train/yolo11n_evt_track.pt"))
    a = ap.parse_args(argv)
    if a.stage == "render":
        if a.episodes < 1 or a.stride < 1 or a.max_steps < 1:
            ap.error(f"--episodes, --stride and --max-steps must be >= 1, got {a.episodes}, {a.stride}, {a.max_steps}")
        render(a.data, a.episodes, a.stride, a.image_size, a.max_steps, a.seed_start)
    else:
        if not (a.data / "data.yaml").is_file():
            ap.error(f"--data {a.data} has no data.yaml: run the render stage first")
        train(a.data, a.out, a.epochs, a.image_size, a.batch, a.workers, a.resume, a.weights_out)


if __name__ == "__main__":
    main()
