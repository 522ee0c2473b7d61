"""The reference checkpoint's keys -> the paper preset's keys (pure functions, tested alone).

Reference (``../shared/docs/REFERENCE_MODEL.md``)          ours (``RefertrackPolicy`` with the paper preset)
    llm.*                                                  llm.*                     (Qwen3, embeddings tied)
    proj.net.{0,1,3}                                       vision.projector.{0,1,3}
    tvi.base_emb.weight            (1, D)                  tvi.base                  (D)
    tvi.yaw_proj.{0,1,3}                                   tvi.angle_mlp.{0,1,3}
    tvi.time_proj.{0,1,3}                                  tvi.time_mlp.{0,1,3}
    tvi.bbox_proj.{0,1,3}                                  p_bbox.{0,1,3}            (shared by TVBI and the catalog)
    planner.mlp.{0,1,3,5}                                  planner.net.{0,1,3,5}
    act_token                      (1, 1, D)               act_token
    null_bbox_emb                  (D)                     null_bbox_emb
    alpha_task                     (1, 1, 3)               dropped, as the reference's loader does (the scale comes
                                                           from model_config.json)
The vision encoders are not in the released checkpoint, and never in a converted one (DINOv3's licence is gated).
"""

from __future__ import annotations

import re

import torch

RULES: tuple[tuple[str, str], ...] = (
    (r"llm\.(.+)", r"llm.\1"),
    (r"proj\.net\.(\d+)\.(weight|bias)", r"vision.projector.\1.\2"),
    (r"tvi\.base_emb\.weight", "tvi.base"),
    (r"tvi\.yaw_proj\.(.+)", r"tvi.angle_mlp.\1"),
    (r"tvi\.time_proj\.(.+)", r"tvi.time_mlp.\1"),
    (r"tvi\.bbox_proj\.(.+)", r"p_bbox.\1"),
    (r"planner\.mlp\.(.+)", r"planner.net.\1"),
    (r"act_token", "act_token"),
    (r"null_bbox_emb", "null_bbox_emb"),
)
IGNORED = ("alpha_task",)  # a buffer the reference's loader drops
SQUEEZED = ("tvi.base",)  # ours drops the leading axis of the reference's shape: (1, D) -> (D,)
NOT_CONVERTED = ("vision.encoder.",)  # loaded from their own ids at build time, never bundled
TIED = {"llm.lm_head.weight": "llm.model.embed_tokens.weight"}  # may be absent on either side when tied


class ConversionError(ValueError):
    """A reference checkpoint that does not fit the target policy: names the keys and shapes."""


def map_key(key: str) -> str | None:
    """The target key of a reference key; None for an ignored one. An unknown key raises ConversionError."""
    if key in IGNORED:
        return None
    for pattern, repl in RULES:
        if re.fullmatch(pattern, key):
            return re.sub(f"^{pattern}$", repl, key)
    raise ConversionError(f"extra key in the reference checkpoint, not in the reference layout: {key!r}")


def unwrap_container(obj: object) -> dict[str, torch.Tensor]:
    """``{"model_state": sd}``, ``{"model_state_dict": sd}`` or a bare state dict; a ``module.`` prefix is stripped."""
    if not isinstance(obj, dict):
        raise ConversionError(f"the checkpoint is a {type(obj).__name__}, expected a dict holding the state dict")
    sd = obj.get("model_state") or obj.get("model_state_dict") or obj
    if not isinstance(sd, dict) or not sd:
        raise ConversionError("the checkpoint holds no state dict (keys 'model_state' / 'model_state_dict', or bare)")
    bad = [k for k, v in sd.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise ConversionError(f"state dict entries that are not named tensors: {bad[:5]}")
    return {k.removeprefix("module."): v for k, v in sd.items()}


def map_state_dict(
    source: dict[str, torch.Tensor], target: dict[str, torch.Tensor]
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Maps every reference key onto ``target`` (the policy's state dict: names, shapes and dtypes).

    Returns the converted tensors (cast to the target's dtypes) and the ignored keys. Raises ConversionError naming
    every extra key (unknown, or absent from the target), every missing one (a target key that no reference key
    provides, the vision encoders excepted) and every shape mismatch.
    """
    out: dict[str, torch.Tensor] = {}
    ignored, extra, shapes = [], [], []
    for key, value in source.items():
        try:
            dst = map_key(key)
        except ConversionError:
            extra.append(key)
            continue
        if dst is None:
            ignored.append(key)
            continue
        if dst not in target:
            if dst in TIED and TIED[dst] in source:  # the tied copy of the embedding: the target keeps one
                ignored.append(key)
                continue
            extra.append(f"{key} (-> {dst}, not in the target policy)")
            continue
        want = tuple(target[dst].shape)
        expected_src = (1, *want) if dst in SQUEEZED else want
        if tuple(value.shape) != expected_src:
            shapes.append(f"{key}: {tuple(value.shape)}, expected {expected_src} (-> {dst})")
            continue
        out[dst] = value.reshape(want).to(target[dst].dtype)
    for dst, src in TIED.items():  # a tied LM head given only once
        if dst in target and dst not in out and src in out:
            out[dst] = out[src]
    missing = [k for k in target if k not in out and not k.startswith(NOT_CONVERTED)]
    problems = []
    if missing:
        problems.append(f"missing keys (the target policy has them, the checkpoint does not): {missing}")
    if extra:
        problems.append(f"extra keys: {extra}")
    if shapes:
        problems.append(f"shape mismatches: {shapes}")
    if problems:
        raise ConversionError("; ".join(problems))
    return out, ignored
