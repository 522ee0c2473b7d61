"""A synthetic reference-format checkpoint at tiny sizes, built from the fact sheet (../shared/docs/REFERENCE_MODEL.md).

Keys and shapes, with D the LLM width and C the vision channels:
    llm.*                                 a Qwen3ForCausalLM state dict, vocabulary resized to the tokenizer
    proj.net.{0,1,3}                      LayerNorm(C) -> Linear(C, D) -> GELU -> Linear(D, D)
    tvi.base_emb.weight                   (1, D)
    tvi.{yaw,time,bbox}_proj.{0,1,3}      Linear(in, D) -> LayerNorm(D) -> GELU -> Linear(D, D); in = 2, 1, 4
    planner.mlp.{0,1,3,5}          LayerNorm(D) -> Linear(D, 2D) -> GELU -> Linear(2D, 2D) -> GELU -> Linear(2D, 24)
    act_token (1, 1, D), null_bbox_emb (D), alpha_task (1, 1, 3)
Written independently of the converter's key map, so the test checks one against the other.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from transformers import Qwen3Config, Qwen3ForCausalLM

from lerobot_refertrack.policy.tokenizer import build_tokenizer, default_tiny_vocab

K = 4  # max_candidates
HISTORY = 3  # history frames (the window is HISTORY + 1)
D, C = 32, 24  # LLM width; vision channels = tiny SigLIP 16 + tiny DINOv3 8
IMG = 32

# RefertrackConfig fields that make the paper preset tiny: models built from configs, nothing downloaded
BASE_CONFIG = {
    "llm_name_or_path": "",
    "siglip_name_or_path": "",
    "dino_name_or_path": "",
    "tiny_dino_family": "dinov3",
    "model_dtype": "float32",
    "image_size": IMG,
    "fine_grid": 2,
    "coarse_grid": 1,
    "max_instruction_tokens": 16,
    "tiny_llm_hidden_size": D,
    "tiny_llm_layers": 2,
    "tiny_llm_heads": 2,
    "tiny_llm_kv_heads": 1,
    "tiny_llm_intermediate_size": 64,
    "tiny_vit_hidden_size": 16,
    "tiny_dino_hidden_size": 8,
    "tiny_vit_layers": 1,
    "tiny_vit_heads": 2,
    "tiny_vit_patch_size": 8,
    "wrong_target_rate": 0.0,
}

MODEL_CONFIG = {
    "llm_name": "Qwen/Qwen3-4B",
    "view_list": ["forward"],
    "history": HISTORY,
    "n_waypoints": 8,
    "vision_feat_dim": C,
    "max_candidates": K,
    "alpha_xy": 0.535,
    "alpha_yaw": 1.572,
    "use_tanh_actions": True,
    "bbox_injection": "add",
}


def _mlp(prefix: str, d_in: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Linear(in, D) -> LayerNorm(D) -> GELU -> Linear(D, D): indices 0, 1, 3."""
    return {
        f"{prefix}.0.weight": torch.randn(D, d_in, generator=gen) * 0.3,
        f"{prefix}.0.bias": torch.randn(D, generator=gen) * 0.1,
        f"{prefix}.1.weight": 1 + 0.1 * torch.randn(D, generator=gen),
        f"{prefix}.1.bias": 0.1 * torch.randn(D, generator=gen),
        f"{prefix}.3.weight": torch.randn(D, D, generator=gen) * 0.2,
        f"{prefix}.3.bias": torch.randn(D, generator=gen) * 0.1,
    }


def reference_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    vocab = len(build_tokenizer("", default_tiny_vocab(), K, "reference"))
    llm = Qwen3ForCausalLM(
        Qwen3Config(
            vocab_size=vocab,
            hidden_size=D,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            head_dim=D // 2,
            max_position_embeddings=4096,
            tie_word_embeddings=True,
        )
    )
    sd = {f"llm.{k}": v.clone() for k, v in llm.state_dict().items()}
    sd |= {
        "proj.net.0.weight": 1 + 0.1 * torch.randn(C, generator=gen),
        "proj.net.0.bias": 0.1 * torch.randn(C, generator=gen),
        "proj.net.1.weight": torch.randn(D, C, generator=gen) * 0.2,
        "proj.net.1.bias": torch.randn(D, generator=gen) * 0.1,
        "proj.net.3.weight": torch.randn(D, D, generator=gen) * 0.2,
        "proj.net.3.bias": torch.randn(D, generator=gen) * 0.1,
        "tvi.base_emb.weight": torch.randn(1, D, generator=gen),
    }
    for name, d_in in (("yaw", 2), ("time", 1), ("bbox", 4)):
        sd |= _mlp(f"tvi.{name}_proj", d_in, gen)
    sd |= {
        "planner.mlp.0.weight": 1 + 0.1 * torch.randn(D, generator=gen),
        "planner.mlp.0.bias": 0.1 * torch.randn(D, generator=gen),
        "planner.mlp.1.weight": torch.randn(2 * D, D, generator=gen) * 0.2,
        "planner.mlp.1.bias": torch.randn(2 * D, generator=gen) * 0.1,
        "planner.mlp.3.weight": torch.randn(2 * D, 2 * D, generator=gen) * 0.2,
        "planner.mlp.3.bias": torch.randn(2 * D, generator=gen) * 0.1,
        "planner.mlp.5.weight": torch.randn(24, 2 * D, generator=gen) * 0.2,
        "planner.mlp.5.bias": torch.randn(24, generator=gen) * 0.1,
        "act_token": torch.randn(1, 1, D, generator=gen) * 0.02,
        "null_bbox_emb": torch.randn(D, generator=gen),
        "alpha_task": torch.tensor([[[0.535, 0.535, 1.572]]]),
    }
    return sd


def write_reference_folder(root: Path, state: dict[str, torch.Tensor] | None = None, **container) -> Path:
    """root/refertrack_qwen3_4b.pt ({"epoch", "step", "model_state"} with DDP's ``module.`` prefix) + model_config."""
    root.mkdir(parents=True, exist_ok=True)
    state = reference_state_dict() if state is None else state
    obj = {"epoch": 3, "step": 1000, "model_state": {f"module.{k}": v for k, v in state.items()}, **container}
    torch.save(obj, root / "refertrack_qwen3_4b.pt")
    (root / "model_config.json").write_text(json.dumps(MODEL_CONFIG))
    (root / "base_config.json").write_text(json.dumps(BASE_CONFIG))
    return root
