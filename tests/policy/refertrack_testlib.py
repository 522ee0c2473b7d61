"""Tiny configs and synthetic batches for the policy tests (CPU, small shapes)."""

from __future__ import annotations

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_refertrack import schema
from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig

IMG = 32  # test frames are 32x32 (the CNN maps them to a 4x4 grid)
INSTRUCTIONS = ["Follow the person wearing a red top and blue pants.", "Track the first person you see"]


def tiny_config(**overrides) -> RefertrackConfig:
    k = overrides.pop("num_slots", 4)
    base = dict(
        preset="tiny",
        device="cpu",
        num_slots=k,
        history_len=4,
        image_size=IMG,
        max_instruction_tokens=16,
        fine_grid=4,
        coarse_grid=2,
        num_waypoints=4,
        tiny_llm_hidden_size=32,
        tiny_llm_layers=2,
        tiny_llm_heads=2,
        tiny_llm_kv_heads=1,
        tiny_llm_intermediate_size=64,
        cnn_channels=(8, 16, 16, 16, 16),
        pointer_dim=16,
        wrong_target_rate=0.0,
        history_dropout=0.0,  # training-time randomness off, so that train-mode passes are comparable
        # the batches of most tests carry no measured velocity: state_input and answer_box (on in the tiny preset)
        # are tested with their own batches in test_state_and_answer_box.py
        state_input=False,
        answer_box=False,
    )
    base.update(overrides)
    cfg = RefertrackConfig(**base)
    cfg.input_features = {
        schema.IMAGE_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, IMG, IMG)),
        schema.STATE_KEY: PolicyFeature(type=FeatureType.STATE, shape=(3,)),
        schema.CATALOG_BOXES_KEY: PolicyFeature(type=FeatureType.STATE, shape=(k, 4)),
        schema.CATALOG_VALID_KEY: PolicyFeature(type=FeatureType.STATE, shape=(k,)),
    }
    cfg.output_features = {schema.ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(3,))}
    return cfg


def random_catalog(gen: torch.Generator, b: int, t: int, k: int, n_valid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, T, K, 4) boxes with the first n_valid rows real, (B, T, K) valid."""
    xy = torch.rand(b, t, k, 2, generator=gen) * 0.6
    wh = 0.1 + torch.rand(b, t, k, 2, generator=gen) * 0.3
    boxes = torch.cat([xy, xy + wh], dim=-1)
    valid = torch.zeros(b, t, k)
    valid[:, :, :n_valid] = 1
    return boxes * valid.unsqueeze(-1), valid


def episode(seed: int, steps: int, b: int, k: int, n_valid: int = 3) -> dict[str, torch.Tensor]:
    """Per-step streams for B envs: images (S, B, 3, h, w), catalogs (S, B, K, 4)/(S, B, K), GT slots (S, B).

    Rows are valid at random (about 70% of the first n_valid), so some steps may only allow <NO_EXIST> (slot K).
    """
    gen = torch.Generator().manual_seed(seed)
    images = torch.rand(steps, b, 3, IMG, IMG, generator=gen)
    boxes, valid = random_catalog(gen, steps, b, k, n_valid)  # (S, B, K, 4)
    valid = valid * (torch.rand(steps, b, k, generator=gen) < 0.7)  # rows come and go, some steps have none
    boxes = boxes * valid.unsqueeze(-1)
    slots = torch.randint(0, n_valid, (steps, b), generator=gen)
    slots = torch.where(valid.gather(2, slots.unsqueeze(-1)).squeeze(-1) > 0, slots, torch.full_like(slots, k))
    state = torch.randn(steps, b, 3, generator=gen) * 0.5  # measured body velocity [vx, vy, wz]
    return {"images": images, "boxes": boxes, "valid": valid, "slots": slots, "state": state}


def stream_obs(ep: dict, step: int, extra: dict | None = None) -> dict:
    """One streaming step's observation of an ``episode()`` (frame, catalog, instructions), plus the ``extra`` keys
    (schema key -> tensor) whose value is not None."""
    obs = {
        schema.IMAGE_KEY: ep["images"][step],
        schema.CATALOG_BOXES_KEY: ep["boxes"][step],
        schema.CATALOG_VALID_KEY: ep["valid"][step],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    return obs | {k: v for k, v in (extra or {}).items() if v is not None}


class ConstantFollower:
    """A baseline-shaped controller (``reset(obs, env)``, ``act(obs, env)``) that always sends ``command`` and follows
    catalog row 0: what a baseline wrapper (stall recovery, steering) is tested around."""

    def __init__(self, command: list[float]) -> None:
        self.command = np.asarray(command, dtype=np.float32)

    def reset(self, obs: dict, env) -> None:
        pass

    def act(self, obs: dict, env) -> tuple[np.ndarray, int]:
        return self.command.copy(), 0


def window_batch(ep: dict, step: int, h: int, slots: torch.Tensor, m: int, task: list[str]) -> dict:
    """The training batch LeRobot would build at ``step``: frames step-H+1..step, the start padded by frame 0.

    slots (S, B): the slot at each step (the model's own choices), giving the history boxes.
    """
    idx = [max(step - j, 0) for j in range(h - 1, -1, -1)]
    pad = torch.tensor([step - j < 0 for j in range(h - 1, -1, -1)])
    b = ep["images"].shape[1]
    k = ep["boxes"].shape[2]
    boxes = ep["boxes"][idx].transpose(0, 1)  # (B, H, K, 4)
    valid = ep["valid"][idx].transpose(0, 1)
    sl = slots[idx].transpose(0, 1)  # (B, H)
    padded = torch.cat([boxes, torch.zeros(b, h, 1, 4)], dim=2)
    target_box = torch.gather(padded, 2, sl[..., None, None].expand(-1, -1, 1, 4)).squeeze(2)  # (B, H, 4)
    target_box = torch.where((sl == k).unsqueeze(-1), torch.zeros_like(target_box), target_box)
    gen = torch.Generator().manual_seed(step)
    return {
        schema.IMAGE_KEY: ep["images"][idx].transpose(0, 1),
        f"{schema.IMAGE_KEY}_is_pad": pad.unsqueeze(0).expand(b, h),
        schema.CATALOG_BOXES_KEY: boxes,
        schema.CATALOG_VALID_KEY: valid,
        schema.TARGET_SLOT_KEY: sl.unsqueeze(-1),
        schema.TARGET_BOX_KEY: target_box,
        f"{schema.TARGET_BOX_KEY}_is_pad": pad.unsqueeze(0).expand(b, h),
        schema.ACTION_KEY: torch.randn(b, m, 3, generator=gen) * 0.3,
        schema.STATE_KEY: ep["state"][idx].transpose(0, 1),  # (B, H, 3)
        schema.TASK_KEY: task,
    }


def save_base_models(root, image_size: int = IMG):
    """Same-class tiny base models saved as a hub download would be: a Qwen3 LLM + its tokenizer (root/llm), a
    SigLIP (root/siglip) and a DINOv2 (root/dino). Returns (llm, siglip, dino)."""
    from transformers import (
        Dinov2Config,
        Dinov2Model,
        Qwen3Config,
        Qwen3ForCausalLM,
        SiglipVisionConfig,
        SiglipVisionModel,
    )

    from lerobot_refertrack.policy.tokenizer import _tiny_tokenizer, default_tiny_vocab

    tok = _tiny_tokenizer(tuple(default_tiny_vocab()))
    llm = Qwen3ForCausalLM(
        Qwen3Config(
            vocab_size=len(tok) + 40,  # spare rows, as Qwen3 has: nothing is resized
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            head_dim=16,
            tie_word_embeddings=True,
        )
    )
    llm.save_pretrained(root / "llm")
    tok.save_pretrained(root / "llm")
    vit = dict(intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=image_size)
    sig = SiglipVisionModel(SiglipVisionConfig(hidden_size=32, patch_size=8, **vit))
    sig.save_pretrained(root / "siglip")
    dino = Dinov2Model(Dinov2Config(hidden_size=16, patch_size=16, **{**vit, "intermediate_size": 32}))
    dino.save_pretrained(root / "dino")
    return llm, sig, dino


def by_path_config(root, **overrides) -> RefertrackConfig:
    """The paper-class build (Qwen3 + SigLIP + DINO by path, frozen encoders) on the models of save_base_models."""
    base = dict(
        vision_backbone="hf",
        llm_name_or_path=str(root / "llm"),
        siglip_name_or_path=str(root / "siglip"),
        dino_name_or_path=str(root / "dino"),
        freeze_vision_encoders=True,
        catalog_appearance="none",
        aux_attribute_loss_weight=0.0,
    )
    return tiny_config(**{**base, **overrides})


def history_boxes(policy, batch: dict) -> torch.Tensor:
    """The TVBI boxes ``predict_window`` hands to the prefix, (B, H-1, 4)."""
    seen = {}
    prefix = policy._prefix

    def spy(*args, **kwargs):
        seen["boxes"] = args[7]  # hist_boxes (B, H-1, 4)
        return prefix(*args, **kwargs)

    policy._prefix = spy
    try:
        policy.predict_window(batch)
    finally:
        policy._prefix = prefix
    return seen["boxes"]
