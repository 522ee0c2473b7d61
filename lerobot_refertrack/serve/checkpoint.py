"""An untrained tiny checkpoint (random weights, the tiny preset, nothing downloaded) for smoke runs and load tests.

It has the layout ``lerobot-train`` writes (``config.json``, ``model.safetensors`` and both processors), so the
server, ``lerobot-rollout`` and ``refertrack-eval`` load it by path like a trained one. Its actions mean nothing.

    python -m lerobot_refertrack.serve.checkpoint outputs/tiny_untrained --detector hog
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def tiny_deploy_config(detector: str = "hog", image_size: int = 64, num_slots: int = 8, **overrides):
    """The tiny preset with ``detector`` in its preprocessor and the features ``lerobot-train`` would have given it."""
    from lerobot_refertrack.policy import RefertrackConfig

    base = dict(preset="tiny", device="cpu", detector=detector, image_size=image_size, num_slots=num_slots)
    cfg = RefertrackConfig(**(base | overrides))
    cfg.set_camera_catalog_features(track_id=True)
    return cfg


def write_tiny_checkpoint(
    path: str | Path, detector: str = "hog", image_size: int = 64, num_slots: int = 8, seed: int = 0, **overrides
) -> Path:
    """Builds the tiny policy from its config with ``detector`` in the preprocessor and saves it under ``path``."""
    from lerobot_refertrack.policy import RefertrackPolicy, make_refertrack_pre_post_processors

    torch.manual_seed(seed)
    cfg = tiny_deploy_config(detector, image_size, num_slots, **overrides)
    policy = RefertrackPolicy(cfg)
    pre, post = make_refertrack_pre_post_processors(cfg)
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="write an untrained tiny refertrack checkpoint")
    ap.add_argument("output", type=Path)
    ap.add_argument("--detector", default="hog", help="'none', 'hog', 'yolo', 'yolo:<weights>[@imgsz]' or 'yolo_evt'")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--num-slots", type=int, default=8)
    a = ap.parse_args(argv)
    print(write_tiny_checkpoint(a.output, a.detector, a.image_size, a.num_slots))


if __name__ == "__main__":
    main()
