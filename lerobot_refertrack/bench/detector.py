"""``refertrack-bench detector``: a pixel detector's recall and precision on held-out ``evt_track`` renders.

The oracle expert drives val-suite episodes (seeds disjoint from training), so the frames look like a follower's; the
segmentation render gives each person's exact visible box. A ground-truth person counts when its box is at least
``--min-height-frac`` of the image tall and at least ``--min-visible-frac`` of its box is visible (a smaller or more
occluded person is neither required nor penalized: a detection matching it is ignored). Matching is greedy by IoU.
``target recall``: the share of frames with a counted target in which the target is detected (what referring needs).
``--detector sim`` scores the simulator's detector model of the ground truth on the same frames.

    refertrack-bench detector --detector hog --split DT --episodes 6 --stride 5 --image-size 128
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.perception.detector import GroundTruth, make_detector
from lerobot_refertrack.perception.matching import DetectionCounts, greedy_matches


def evaluate_detector(
    spec: str,
    split: str,
    episodes: int,
    stride: int,
    image_size: int,
    max_steps: int,
    min_iou: float,
    min_height_frac: float,
    min_visible_frac: float,
    first_episode: int = 0,
) -> dict:
    """Recall, precision and target recall of ``spec`` on val-suite episodes of ``split`` (seeds from first_episode)."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.expert.oracle import OracleExpert
    from lerobot_refertrack.sim import GYM_NAMESPACE

    det = make_detector(spec, image_size=image_size)
    env = gym.make(
        f"{GYM_NAMESPACE}/{split}", image_size=image_size, suite="val", render_mode=None, max_steps=max_steps
    )
    expert = OracleExpert()
    counts, frames, seconds = DetectionCounts(), 0, 0.0
    target_seen, target_found = 0, 0
    try:
        for ep in tqdm(range(first_episode, first_episode + episodes), desc=f"{spec} on {split}", unit="ep"):
            obs, _ = env.reset(seed=ep)
            expert.reset()
            det.reset()
            det_rng = np.random.default_rng([ep, 11])  # the sim model's noise, as the env seeds it
            done, t = False, 0
            while not done:
                if t % stride == 0:
                    gt = env.unwrapped.detections
                    h = gt.boxes_px[:, 3] - gt.boxes_px[:, 1]
                    area = np.maximum((gt.boxes_px[:, 2] - gt.boxes_px[:, 0]) * h, 1.0)
                    counted = (h >= min_height_frac * image_size) & (gt.visible_px / area >= min_visible_frac)
                    t0 = time.perf_counter()
                    truth = GroundTruth(gt.boxes_px, gt.ids, gt.visible_px, det_rng) if det.needs_ground_truth else None
                    out = det(obs["pixels"]["front"], ground_truth=truth)
                    seconds += time.perf_counter() - t0
                    frames += 1
                    # detections on ignored (too small / occluded) people are neither TP nor FP
                    ignored = greedy_matches(out.boxes_px, gt.boxes_px[~counted], min_iou)
                    keep = np.setdiff1d(np.arange(len(out.boxes_px)), [p for p, _ in ignored])
                    counts.add(out.boxes_px[keep], gt.boxes_px[counted], min_iou)
                    tgt = np.flatnonzero(gt.is_target & counted)
                    if tgt.size:  # is the target in the catalog? (what referring needs)
                        target_seen += 1
                        target_found += int(len(greedy_matches(out.boxes_px, gt.boxes_px[tgt], min_iou)) > 0)
                obs, _, term, trunc, _ = env.step(expert.act(env.unwrapped.sim_state()))
                done = bool(term or trunc)
                t += 1
    finally:
        env.close()
    return {
        "detector": spec,
        "frames": frames,
        "gt_persons": counts.true_positives + counts.false_negatives,
        "recall": counts.recall,
        "precision": counts.precision,
        "target_recall": target_found / max(target_seen, 1),
        "ms_per_frame": 1000.0 * seconds / max(frames, 1),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="refertrack-bench detector", description=__doc__.split("\n\n")[0])
    ap.add_argument("--detector", default="hog", help="'hog', 'yolo:<weights>', or 'sim' (the ground-truth model)")
    ap.add_argument("--split", default="DT", choices=("STT", "DT", "AT"))
    ap.add_argument("--episodes", type=int, default=6, help="val-suite episodes")
    ap.add_argument("--first-episode", type=int, default=0, help="first val-suite episode (seed)")
    ap.add_argument("--stride", type=int, default=5, help="score every n-th frame")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--max-steps", type=int, default=150, help="steps per episode")
    ap.add_argument("--min-iou", type=float, default=0.5)
    ap.add_argument("--min-height-frac", type=float, default=0.1, help="smaller people are not counted")
    ap.add_argument("--min-visible-frac", type=float, default=0.3, help="more occluded people are not counted")
    a = ap.parse_args(argv)
    try:
        make_detector(a.detector, a.image_size)
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    if a.episodes < 1 or a.stride < 1 or a.max_steps < 1:
        ap.error(f"--episodes, --stride and --max-steps must be >= 1, got {a.episodes}, {a.stride}, {a.max_steps}")
    r = evaluate_detector(
        a.detector,
        a.split,
        a.episodes,
        a.stride,
        a.image_size,
        a.max_steps,
        a.min_iou,
        a.min_height_frac,
        a.min_visible_frac,
        a.first_episode,
    )
    print("| detector | split | image | frames | GT persons | recall | precision | target recall | ms/frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {r['detector']} | {a.split} | {a.image_size} | {r['frames']} | {r['gt_persons']} | {r['recall']:.3f} | "
        f"{r['precision']:.3f} | {r['target_recall']:.3f} | {r['ms_per_frame']:.1f} |"
    )
    return r


if __name__ == "__main__":
    main()
