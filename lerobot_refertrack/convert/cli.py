"""``refertrack-convert --src <folder> --out <checkpoint>``: the released ReferTrack weights as a LeRobot checkpoint.

``--src`` holds ``refertrack_qwen3_4b.pt`` (or ``--weights NAME``) and ``model_config.json``. The pickle is read with
``torch.load(weights_only=True)`` (no arbitrary objects are unpickled). The target is the ``paper`` preset with
``model_config.json``'s numbers (history, waypoints, candidates, planner scale), built from its model ids (Qwen3-4B,
SigLIP, DINOv3: downloaded or cached by transformers); every reference key is mapped (``keymap.py``) and every shape
checked against that policy, then ``<out>`` gets ``model.safetensors`` (no vision encoder weights), ``config.json``,
the pre/post processors and a model card. ``--base-config`` (a JSON dict of ``RefertrackConfig`` fields) replaces the
model ids or sizes, e.g. local folders, or the tiny models of the tests.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from lerobot_refertrack.convert.keymap import NOT_CONVERTED, ConversionError, map_state_dict, unwrap_container

WEIGHTS = "refertrack_qwen3_4b.pt"
MODEL_CONFIG = "model_config.json"
REFERENCE_DEFAULTS = {"history": 31, "n_waypoints": 8, "max_candidates": 20, "alpha_xy": 0.8, "alpha_yaw": 1.572}
REQUIRED_VALUES = {
    "use_tanh_actions": True,
    "bbox_injection": "add",
    "use_refer": True,
    "use_lora": False,
    "use_angle_tvi": True,
}

CARD = """---
library_name: lerobot
pipeline_tag: robotics
tags: [robotics, lerobot, refertrack, embodied-visual-tracking]
base_model: Qwen/Qwen3-4B
---
# ReferTrack-Qwen3-4B, converted for LeRobot (`refertrack` policy)

Converted with `refertrack-convert` from the authors' release `hjyeee/ReferTrack-Qwen3-4B`
(`{weights}`, {n_keys} tensors). The policy is `lerobot_policy_refertrack`'s `paper` preset: {summary}.

- **Vision encoders are not bundled.** They load from their own ids when the policy is built: SigLIP
  `{siglip}` and DINOv3 `{dino}`. DINOv3's licence is gated: accept it on the Hub and log in first.
- **Training data licence.** The released weights were trained with Refer-QA data from SYNTH-PEDES, whose licence
  forbids commercial use. Treat this checkpoint as non-commercial.
- The reference code and Qwen3-4B are Apache-2.0.

Run: `lerobot-eval --policy.path=<this folder> --env.type=evt_track --env.image_size={image_size}
--env.num_slots={num_slots} ...`, or `refertrack-serve`.
"""


def read_model_config(path: Path) -> dict:
    """``model_config.json`` (the reference's training config dump), the values the converter relies on checked."""
    if not path.is_file():
        raise ConversionError(f"{MODEL_CONFIG} not found: {path} (it must sit beside the .pt file)")
    data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise ConversionError(f"{path} must hold a JSON object, got {type(data).__name__}")
    for key, want in REQUIRED_VALUES.items():
        if key in data and data[key] != want:
            raise ConversionError(f"{path}: {key}={data[key]!r}; the paper preset reproduces only {key}={want!r}")
    views = data.get("view_list")
    if views not in (None, ["forward"]):
        raise ConversionError(f"{path}: view_list={views!r}; the paper preset has one forward camera (['forward'])")
    if int(data.get("n_waypoints", 8)) != 8:
        raise ConversionError(f"{path}: n_waypoints={data['n_waypoints']}; the reference's waypoint steps need 8")
    w, h = data.get("bbox_image_w", 384), data.get("bbox_image_h", 384)
    if w != h:
        raise ConversionError(f"{path}: bbox_image_w={w} != bbox_image_h={h}; boxes are normalized by a square frame")
    return {**REFERENCE_DEFAULTS, **data}


def target_config(model_cfg: dict, base: dict, device: str):
    """The paper preset with the reference's numbers; ``base`` fields (ids, sizes) go in first."""
    import dataclasses

    from lerobot_refertrack.policy import RefertrackConfig

    known = {f.name for f in dataclasses.fields(RefertrackConfig)}
    base = {k: v for k, v in base.items() if k != "type"}  # a saved config.json names its type
    unknown = sorted(set(base) - known)
    if unknown:
        raise ConversionError(f"--base-config has fields RefertrackConfig does not know: {unknown}")
    alpha_xy = 1.0 if model_cfg["alpha_xy"] is None else float(model_cfg["alpha_xy"])  # None: the reference's 1.0
    alpha_yaw = 1.0 if model_cfg["alpha_yaw"] is None else float(model_cfg["alpha_yaw"])
    fields = {
        **base,
        "preset": "paper",
        "device": device,
        "history_len": int(model_cfg["history"]) + 1,  # history frames + the current one
        "num_waypoints": int(model_cfg["n_waypoints"]),
        "num_slots": int(model_cfg["max_candidates"]),
        "waypoint_scale": (alpha_xy, alpha_xy, alpha_yaw),
    }
    cfg = RefertrackConfig(**fields)
    cfg.set_camera_catalog_features()
    return cfg


def load_reference_weights(path: Path) -> dict[str, torch.Tensor]:
    """The reference pickle, read with ``weights_only=True``; a pickle with other objects fails with the reason."""
    if not path.is_file():
        raise ConversionError(f"weights file not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # torch raises UnpicklingError or RuntimeError with the offending global
        raise ConversionError(f"{path} cannot be read with torch.load(weights_only=True): {err}") from err
    return unwrap_container(obj)


def convert(src: Path, out: Path, weights: str = WEIGHTS, base: dict | None = None, device: str = "cpu") -> Path:
    """Converts ``src`` (weights + model_config.json) into the LeRobot checkpoint folder ``out``; returns ``out``."""
    from lerobot_refertrack.policy import RefertrackPolicy, make_refertrack_pre_post_processors

    model_cfg = read_model_config(src / MODEL_CONFIG)
    source = load_reference_weights(src / weights)
    cfg = target_config(model_cfg, base or {}, device)
    print(f"building the target policy (paper preset, H={cfg.history_len - 1}+1, K={cfg.num_slots}) ...")
    policy = RefertrackPolicy(cfg)
    feat = policy.vision.projector[0].normalized_shape[0]
    if "vision_feat_dim" in model_cfg and int(model_cfg["vision_feat_dim"]) != feat:
        raise ConversionError(
            f"{MODEL_CONFIG}: vision_feat_dim={model_cfg['vision_feat_dim']}, but the target's encoders give {feat} "
            f"channels ({cfg.siglip_name_or_path or 'tiny SigLIP'} + {cfg.dino_name_or_path or 'tiny DINO'})"
        )
    if "alpha_task" in source:  # the reference's loader also takes the scale from model_config.json, not the buffer
        buffer = [round(float(v), 4) for v in source["alpha_task"].flatten()]
        if buffer != [round(float(v), 4) for v in cfg.waypoint_scale]:
            print(f"note: alpha_task {buffer} in the checkpoint differs from {MODEL_CONFIG}; {MODEL_CONFIG} wins")
    target = policy.state_dict()
    mapped, ignored = map_state_dict(source, target)
    missing, unexpected = policy.load_state_dict(mapped, strict=False)
    left = [k for k in missing if not k.startswith(NOT_CONVERTED)]
    if left or unexpected:  # map_state_dict checked this already; a second guard on the real load
        raise ConversionError(f"loading into the policy left missing {left} and unexpected {unexpected}")
    out.mkdir(parents=True, exist_ok=True)
    keep = {k: v for k, v in policy.state_dict().items() if not k.startswith(NOT_CONVERTED)}
    policy.save_pretrained(out, state_dict=keep)
    pre, post = make_refertrack_pre_post_processors(cfg)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    summary = (
        f"H = {cfg.history_len - 1} history frames + the current one, K = {cfg.num_slots}, {cfg.image_size} px, "
        f"waypoint scale {tuple(cfg.waypoint_scale)}"
    )
    (out / "README.md").write_text(
        CARD.format(
            weights=weights,
            n_keys=len(source),
            summary=summary,
            siglip=cfg.siglip_name_or_path or "(tiny, from the config)",
            dino=cfg.dino_name_or_path or "(tiny, from the config)",
            image_size=cfg.image_size,
            num_slots=cfg.num_slots,
        )
    )
    print(f"converted {len(mapped)} tensors ({', '.join(ignored) or 'none'} ignored) -> {out}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="refertrack-convert", description=__doc__.split("\n\n")[0])
    p.add_argument("--src", type=Path, required=True, help=f"folder with the .pt weights and {MODEL_CONFIG}")
    p.add_argument("--out", type=Path, required=True, help="the LeRobot checkpoint folder to write")
    p.add_argument("--weights", default=WEIGHTS, help=f"weights file name inside --src (default {WEIGHTS})")
    p.add_argument("--base-config", type=Path, help="JSON dict of RefertrackConfig fields (model ids or dirs, sizes)")
    p.add_argument("--device", default="cpu", help="device the policy is built on while converting (default cpu)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.src.is_dir():
        parser.error(f"--src {args.src} is not a folder")
    base = {}
    if args.base_config is not None:
        if not args.base_config.is_file():
            parser.error(f"--base-config {args.base_config} not found")
        base = json.loads(args.base_config.read_text())
        if not isinstance(base, dict):
            parser.error(f"--base-config {args.base_config} must hold a JSON object of RefertrackConfig fields")
    try:
        convert(args.src, args.out, args.weights, base, args.device)
    except ConversionError as err:
        print(f"refertrack-convert: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
