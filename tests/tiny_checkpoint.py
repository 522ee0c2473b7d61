"""A tiny random refertrack checkpoint on disk (policy + processors), for the tools that load one by path."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_refertrack import schema
from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy
from lerobot_refertrack.policy.processor_refertrack import make_refertrack_pre_post_processors

sys.path.insert(0, str(Path(__file__).parent / "policy"))
from refertrack_testlib import tiny_config  # noqa: E402


def write_tiny_checkpoint(path: Path, num_slots: int = 4, image_size: int = 64, seed: int = 0, **overrides) -> Path:
    """Writes a randomly initialised tiny policy (``num_slots`` rows, ``image_size`` px frames, config
    ``overrides``) to ``path``."""
    torch.manual_seed(seed)
    cfg = tiny_config(num_slots=num_slots, image_size=image_size, max_instruction_tokens=32, **overrides)
    cfg.input_features[schema.IMAGE_KEY] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size))
    policy = RefertrackPolicy(cfg).eval()
    pre, post = make_refertrack_pre_post_processors(cfg)
    path = Path(path)
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path
