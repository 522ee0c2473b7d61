"""The base models' architecture configs without a download: a local folder's config.json, or a packaged copy of the
paper's base models (``data/base_configs/``). Used with ``base_weights="random"`` (benchmarks) and by the sizing
script."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from transformers import CONFIG_MAPPING, AutoConfig, PretrainedConfig

PACKAGED: dict[str, str] = {
    "Qwen/Qwen3-4B": "qwen3-4b.json",
    "google/siglip-so400m-patch14-384": "siglip-so400m-patch14-384.json",
    "facebook/dinov2-small": "dinov2-small.json",
    "facebook/dinov3-vits16-pretrain-lvd1689m": "dinov3-vits16.json",
}


def base_config(name_or_path: str) -> PretrainedConfig:
    """The architecture config of ``name_or_path`` (a SigLIP's vision part only), read from disk, never the Hub."""
    path = Path(name_or_path)
    if (path / "config.json").is_file():
        cfg = AutoConfig.from_pretrained(path)
        return getattr(cfg, "vision_config", None) or cfg
    if name_or_path not in PACKAGED:
        raise ValueError(
            f"no architecture config for {name_or_path!r} without a download: give a local folder with a config.json "
            f"or one of {sorted(PACKAGED)}"
        )
    text = resources.files("lerobot_refertrack.policy").joinpath(f"data/base_configs/{PACKAGED[name_or_path]}")
    raw = json.loads(text.read_text())
    raw.pop("architectures", None)
    return CONFIG_MAPPING[raw.pop("model_type")](**raw)
