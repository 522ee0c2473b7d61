"""The frozen-feature cache: its on-disk layout, and the preprocessor step that reads it during training.

``refertrack-cache-features`` (``lerobot_refertrack/features_cli.py``) writes a cache dataset: the source
LeRobotDataset without its video, plus ``observation.feature_row`` (the frame's row in the cache), and ``features/``:
- ``fine.npy``   (N, f, C) float32: the frozen encoders' feature grid of every frame, average-pooled to fine_grid^2;
- ``coarse.npy`` (N, c, C) float32: the same, pooled to coarse_grid^2;
- ``meta.json``: what produced them (encoders, image size, grids, dtypes) and how many rows are done.
Both are pooled BEFORE the (trained) projector, so they stay valid while the policy trains. Because
``observation.feature_row`` is an ``observation.*`` key, LeRobot windows it like the frames (H rows per sample, the
episode start repeated with ``_is_pad``), so the step below gathers exactly the frames the live path would decode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from lerobot_refertrack.policy.configuration_refertrack import FEATURE_ROW_KEY, RefertrackConfig

FINE_FILE, COARSE_FILE, META_FILE = "fine.npy", "coarse.npy", "meta.json"
FEATURES_DIR = "features"  # inside the cache dataset's root
CACHED_FINE_KEY = "observation.features.fine"  # (B, f, C): the current frame (same names as modeling's)
CACHED_COARSE_KEY = "observation.features.coarse"  # (B, H, c, C): the window's frames, the current one last


def cache_fingerprint(config: RefertrackConfig) -> dict[str, Any]:
    """The config fields the cached features depend on; a cache is only read by a policy with the same values."""
    return {
        "vision_backbone": config.vision_backbone,
        "siglip_name_or_path": config.siglip_name_or_path,
        "dino_name_or_path": config.dino_name_or_path,
        "model_dtype": config.model_dtype,
        "dtype": config.dtype,
        "image_size": config.image_size,
        "fine_grid": config.fine_grid,
        "coarse_grid": config.coarse_grid,
        "siglip_image_mean": list(config.siglip_image_mean),
        "siglip_image_std": list(config.siglip_image_std),
        "dino_image_mean": list(config.dino_image_mean),
        "dino_image_std": list(config.dino_image_std),
        # how frames become the grid (issue 12's reference switches)
        "vision_fusion": config.vision_fusion,
        "frame_padding": config.frame_padding,
        "resize_mode": config.resize_mode,
        "tiny_dino_family": config.tiny_dino_family,
    }


def read_meta(features_dir: Path) -> dict[str, Any]:
    path = Path(features_dir) / META_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {features_dir} a refertrack-cache-features features/ folder?")
    return json.loads(path.read_text())


@dataclass
@ProcessorStepRegistry.register(name="refertrack_feature_cache_processor")
class FeatureCacheProcessorStep(ObservationProcessorStep):
    """Training on a cache dataset: ``observation.feature_row`` (B, H) -> the cached fine (B, f, C) features of the
    current frame and the coarse (B, H, c, C) ones of the whole window. Without the row key (live frames, inference)
    it passes the observation through."""

    features_dir: str = ""  # the cache's features/ folder
    fingerprint: dict | None = None  # cache_fingerprint() of the policy config; checked against meta.json

    def __post_init__(self):
        self._fine = self._coarse = None

    @classmethod
    def for_config(cls, config: RefertrackConfig) -> FeatureCacheProcessorStep:
        return cls(features_dir=config.feature_cache, fingerprint=cache_fingerprint(config))

    def _open(self) -> None:
        meta = read_meta(Path(self.features_dir))
        if meta["done"] != meta["num_frames"]:
            raise ValueError(
                f"the feature cache {self.features_dir} holds {meta['done']} of {meta['num_frames']} frames: "
                "rerun refertrack-cache-features to finish it"
            )
        if self.fingerprint is not None:
            saved = meta["fingerprint"]
            diff = {k: (saved.get(k), v) for k, v in self.fingerprint.items() if saved.get(k) != v}
            if diff:
                raise ValueError(f"the feature cache {self.features_dir} was made with other settings: {diff}")
        root = Path(self.features_dir)
        self._fine = np.load(root / FINE_FILE, mmap_mode="r")  # (N, f, C)
        self._coarse = np.load(root / COARSE_FILE, mmap_mode="r")  # (N, c, C)

    def observation(self, observation: dict) -> dict:
        if FEATURE_ROW_KEY not in observation:
            return observation
        if self._fine is None:
            self._open()
        obs = dict(observation)
        rows = torch.as_tensor(obs.pop(FEATURE_ROW_KEY)).long()
        rows = rows.squeeze(-1) if rows.dim() == 3 else rows  # (B, H)
        if rows.dim() != 2:
            raise ValueError(f"{FEATURE_ROW_KEY} must be (B, H) rows of the cache, got {tuple(rows.shape)}")
        n = self._fine.shape[0]
        if rows.min() < 0 or rows.max() >= n:
            raise ValueError(f"{FEATURE_ROW_KEY} has rows outside the cache's [0, {n}): {rows.min()}..{rows.max()}")
        r = rows.cpu().numpy()
        obs[CACHED_FINE_KEY] = torch.from_numpy(np.ascontiguousarray(self._fine[r[:, -1]]))  # (B, f, C)
        window = np.ascontiguousarray(self._coarse[r.reshape(-1)])  # (B*H, c, C)
        obs[CACHED_COARSE_KEY] = torch.from_numpy(window).view(*r.shape, *window.shape[1:])
        return obs

    def get_config(self) -> dict[str, Any]:
        return {"features_dir": self.features_dir, "fingerprint": self.fingerprint}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
