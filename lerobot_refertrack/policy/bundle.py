"""What a checkpoint folder holds besides ``model.safetensors``, so that ``from_pretrained(folder)`` downloads nothing.

Written by ``RefertrackPolicy._save_pretrained`` (so by ``lerobot-train``'s checkpoints too):
- ``llm/config.json``: the fine-tuned LLM's architecture (its weights are in ``model.safetensors``);
- ``tokenizer/``: the tokenizer with ReferTrack's special tokens (the preprocessor carries its own copy);
- ``siglip_config/``, ``dino_config/``: the frozen encoders' configs, for reference and for sizing (``bench/size.py``).

Frozen encoders loaded from a hub id or a path are NOT bundled: their weights are left out of ``model.safetensors``
(DINOv3's licence is gated, ``../shared/docs/REFERENCE_MODEL.md``) and load from the local Hugging Face cache or the
path in ``siglip_name_or_path`` / ``dino_name_or_path``. Tiny encoders built from configs are bundled (they have no
other source). While ``from_pretrained`` builds the policy, ``loading_from(folder)`` tells ``__init__`` to take the LLM
and the tokenizer from the folder.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

LLM_DIR = "llm"
TOKENIZER_DIR = "tokenizer"
SIGLIP_CONFIG_DIR = "siglip_config"
DINO_CONFIG_DIR = "dino_config"

_ACTIVE: ContextVar[Path | None] = ContextVar("refertrack_bundle", default=None)


@contextmanager
def loading_from(folder: str | Path) -> Iterator[None]:
    """Within this block, a RefertrackPolicy built takes its LLM architecture and tokenizer from ``folder``."""
    token = _ACTIVE.set(Path(folder))
    try:
        yield
    finally:
        _ACTIVE.reset(token)


def llm_config_dir() -> Path | None:
    """The active bundle's LLM config folder, if the folder holds one."""
    folder = _ACTIVE.get()
    return folder / LLM_DIR if folder is not None and (folder / LLM_DIR / "config.json").is_file() else None


def tokenizer_dir() -> Path | None:
    """The active bundle's tokenizer folder, if the folder holds one."""
    folder = _ACTIVE.get()
    return folder / TOKENIZER_DIR if folder is not None and (folder / TOKENIZER_DIR).is_dir() else None


def unbundled_prefixes(config) -> tuple[str, ...]:
    """State-dict prefixes left out of ``model.safetensors``: frozen encoders that load from an id or a path."""
    if config.vision_backbone != "hf" or not config.freeze_vision_encoders or config.base_weights == "random":
        return ()
    out = []
    if config.siglip_name_or_path:
        out.append("vision.encoder.siglip.")
    if config.dino_name_or_path:
        out.append("vision.encoder.dino.")
    return tuple(out)


def save(policy, folder: Path) -> None:
    """Writes the LLM config, the tokenizer and the encoder configs of ``policy`` into ``folder``."""
    cfg = policy.config
    if cfg.llm_name_or_path:
        policy.llm.config.save_pretrained(folder / LLM_DIR)
    if cfg.tokenizer_source:
        policy.tokenizer.save_pretrained(folder / TOKENIZER_DIR)
    enc = policy.vision.encoder
    if cfg.vision_backbone == "hf":
        enc.siglip.config.save_pretrained(folder / SIGLIP_CONFIG_DIR)
        enc.dino.config.save_pretrained(folder / DINO_CONFIG_DIR)
