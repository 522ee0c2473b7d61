"""Pre/post processors of the refertrack policy.

Pre:  rename_observations_processor -> to_batch_processor [-> refertrack_detector_processor, when
      config.detector != "none"; ``processor_detector.py``] -> refertrack_catalog_processor
      -> refertrack_instruction_processor -> device_processor -> normalizer_processor
Post: unnormalizer_processor -> device_processor (cpu)

LeRobot's built-in step names are kept so eval/rollout/fine-tune overrides work. The catalog step batches the custom
keys (AddBatchDimension only batches state and images), turns the dataset's flat catalog (4K,) back into (K, 4) rows
(``schema.as_catalog_rows``: the env's rows pass as they are), validates the boxes, and cuts more than K boxes to the
K largest (``perception.catalog.build_catalog`` rules). The instruction step tokenizes ``task``; its config carries the
tokenizer source and the tiny word list, so a saved pipeline reloads the identical tokenizer offline. Boxes, masks,
ids and labels (``schema.UNNORMALIZED_KEYS``) never reach the normalizer.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.processor.normalize_processor import NormalizerProcessorStep

from lerobot_refertrack import schema
from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig
from lerobot_refertrack.policy.feature_cache import FeatureCacheProcessorStep
from lerobot_refertrack.policy.modeling_refertrack import LANG_MASK_KEY, LANG_TOKENS_KEY
from lerobot_refertrack.policy.processor_detector import detector_steps
from lerobot_refertrack.policy.tokenizer import build_tokenizer, encode_instructions
from lerobot_refertrack.policy.validation import check_catalog


def _as_tensor(x: Any) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))


def fit_catalog(boxes: torch.Tensor, valid: torch.Tensor, track_id: torch.Tensor | None, k: int):
    """(B, N, 4), (B, N), (B, N) -> K rows: valid rows first, the K largest by area (ties by order), zero padding."""
    b, n = boxes.shape[:2]
    area = ((boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])).clamp(min=0)
    key = torch.where(valid > 0, area, torch.full_like(area, -1.0))  # invalid rows sort last
    order = torch.sort(-key, dim=1, stable=True).indices[:, :k]  # (B, min(N, K))
    out_b = boxes.new_zeros(b, k, 4)
    out_v = valid.new_zeros(b, k)
    out_t = torch.full((b, k), -1, dtype=torch.long, device=boxes.device)
    m = order.shape[1]
    out_b[:, :m] = torch.gather(boxes, 1, order[..., None].expand(-1, -1, 4))
    out_v[:, :m] = torch.gather(valid, 1, order)
    if track_id is not None:
        out_t[:, :m] = torch.gather(track_id.long(), 1, order)
    out_b = out_b * out_v.unsqueeze(-1)
    out_t = out_t.masked_fill(out_v == 0, -1)
    return out_b, out_v, out_t


@dataclass
@ProcessorStepRegistry.register(name="refertrack_catalog_processor")
class RefertrackCatalogProcessorStep(ObservationProcessorStep):
    """Batches, validates and fits the catalog keys to K rows. Training windows (B, T, K, 4) are only validated.

    The catalog arrives in either layout (``schema.as_catalog_rows``): rows ``(N, 4)`` / ``(B, N, 4)`` from the env
    or a user, or the dataset's flat ``(4K,)`` / ``(B, 4K)`` / ``(B, T, 4K)``; it leaves as rows.
    """

    num_slots: int = 20

    def __post_init__(self) -> None:
        if self.num_slots < 2:
            raise ValueError(
                f"the refertrack catalog step needs num_slots >= 2, got {self.num_slots}: with one slot the dataset's "
                "flat catalog (4,) and a catalog row (1, 4) cannot be told apart"
            )

    def observation(self, observation: dict) -> dict:
        obs = dict(observation)
        if schema.CATALOG_BOXES_KEY not in obs:
            raise ValueError(
                f"observation lacks {schema.CATALOG_BOXES_KEY!r} (the person boxes: (K, 4) rows or flat (4K,))"
            )
        boxes = _as_tensor(obs[schema.CATALOG_BOXES_KEY]).float()
        if boxes.numel() == 0:  # empty catalog: documented handling, only <NO_EXIST> remains
            boxes = boxes.reshape(*boxes.shape[:-2], 0, 4) if boxes.dim() >= 2 else boxes.reshape(0, 4)
        else:
            boxes = schema.as_catalog_rows(boxes, self.num_slots)  # (..., N, 4)
        valid = obs.get(schema.CATALOG_VALID_KEY)
        valid = (
            (boxes.abs().sum(-1) > 0).float() if valid is None else _as_tensor(valid).float().reshape(boxes.shape[:-1])
        )
        tid = obs.get(schema.CATALOG_TRACK_ID_KEY)
        tid = None if tid is None else _as_tensor(tid).reshape(boxes.shape[:-1])
        if boxes.dim() == 4:  # training window (B, T, K, 4)
            check_catalog(boxes, valid, self.num_slots, schema.CATALOG_BOXES_KEY)
            obs[schema.CATALOG_BOXES_KEY], obs[schema.CATALOG_VALID_KEY] = boxes, valid
            return obs
        if boxes.dim() == 2:  # unbatched (N, 4)
            boxes, valid = boxes.unsqueeze(0), valid.unsqueeze(0)
            tid = None if tid is None else tid.unsqueeze(0)
        # validate the real rows before fitting (a NaN must not be sorted away silently)
        n = boxes.shape[1]
        check_catalog(boxes, valid, n, schema.CATALOG_BOXES_KEY)
        if n != self.num_slots:  # cut (build_catalog rules: K largest) or pad; K rows keep their order
            boxes, valid, tid = fit_catalog(boxes, valid, tid, self.num_slots)
        else:
            boxes = boxes * valid.unsqueeze(-1)
            tid = (
                torch.full(valid.shape, -1, dtype=torch.long) if tid is None else tid.long().masked_fill(valid == 0, -1)
            )
        obs[schema.CATALOG_BOXES_KEY], obs[schema.CATALOG_VALID_KEY] = boxes, valid
        obs[schema.CATALOG_TRACK_ID_KEY] = tid
        return obs

    def get_config(self) -> dict[str, Any]:
        return {"num_slots": self.num_slots}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """The catalog leaves as (K, 4) rows, whichever layout it came in."""
        obs = features.get(PipelineFeatureType.OBSERVATION, {})
        boxes = obs.get(schema.CATALOG_BOXES_KEY)
        if boxes is None:
            return features
        rows = PolicyFeature(type=boxes.type, shape=(self.num_slots, 4))
        return {**features, PipelineFeatureType.OBSERVATION: {**obs, schema.CATALOG_BOXES_KEY: rows}}


@dataclass
@ProcessorStepRegistry.register(name="refertrack_instruction_processor")
class RefertrackInstructionProcessorStep(ObservationProcessorStep):
    """Tokenizes ``task`` into left-padded ids + mask (the policy's own tokenizer: same source, same special tokens).

    A real tokenizer's files travel in the step's state (``state_dict``: one uint8 tensor per file, in the pipeline's
    ``.safetensors``), so a saved preprocessor reloads it offline; it is built lazily, after ``load_state_dict``.
    """

    tokenizer_name: str = ""  # real tokenizer id/dir; "" = the word-level one of ``vocab``
    vocab: list[str] = field(default_factory=list)  # the tiny tokenizer's words (saved with the pipeline)
    num_slots: int = 20
    max_length: int = 64
    vocabulary: str = "ours"  # the special tokens added: "reference" (paper) or "ours" (tiny); see tokenizer.py

    def __post_init__(self):
        self._tokenizer = None
        self._files_dir: tempfile.TemporaryDirectory | None = None

    @property
    def tokenizer(self):
        if self._tokenizer is None:
            self._tokenizer = build_tokenizer(self.tokenizer_name, self.vocab, self.num_slots, self.vocabulary)
        return self._tokenizer

    def state_dict(self) -> dict[str, torch.Tensor]:
        if not self.tokenizer_name:  # the word-level tokenizer is rebuilt from ``vocab``
            return {}
        with tempfile.TemporaryDirectory() as tmp:
            self.tokenizer.save_pretrained(tmp)
            return {
                f"tokenizer_file.{p.name}": torch.frombuffer(bytearray(p.read_bytes()), dtype=torch.uint8)
                for p in sorted(Path(tmp).iterdir())
                if p.is_file()
            }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        files = {k.removeprefix("tokenizer_file."): v for k, v in state.items() if k.startswith("tokenizer_file.")}
        if not files:
            return
        self._files_dir = tempfile.TemporaryDirectory(prefix="refertrack_tokenizer_")
        for name, data in files.items():
            (Path(self._files_dir.name) / name).write_bytes(data.numpy().tobytes())
        self._tokenizer = build_tokenizer(self._files_dir.name, self.vocab, self.num_slots, self.vocabulary)

    def observation(self, observation: dict) -> dict:
        comp = self.transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        task = comp.get(schema.TASK_KEY, observation.get(schema.TASK_KEY))
        if task is None:
            raise ValueError(f"the refertrack preprocessor needs the instruction under {schema.TASK_KEY!r}")
        task = [task] if isinstance(task, str) else list(task)
        ids, mask = encode_instructions(self.tokenizer, task, self.max_length)
        obs = dict(observation)
        obs[LANG_TOKENS_KEY], obs[LANG_MASK_KEY] = ids, mask
        return obs

    def get_config(self) -> dict[str, Any]:
        return {
            "tokenizer_name": self.tokenizer_name,
            "vocab": list(self.vocab),
            "num_slots": self.num_slots,
            "max_length": self.max_length,
            "vocabulary": self.vocabulary,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def make_refertrack_pre_post_processors(
    config: RefertrackConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    **kwargs: Any,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    steps = make_default_policy_processor_steps(config, dataset_stats)
    normalized = {k: f for k, f in config.input_features.items() if k not in schema.UNNORMALIZED_KEYS}
    normalize = NormalizerProcessorStep(
        features={**normalized, **config.output_features},
        norm_map=config.normalization_mapping,
        stats=dataset_stats,
    )
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        *detector_steps(config),
        RefertrackCatalogProcessorStep(num_slots=config.num_slots),
        RefertrackInstructionProcessorStep(
            tokenizer_name=config.tokenizer_source,
            vocab=list(config.tiny_vocab or []),
            num_slots=config.num_slots,
            max_length=config.max_instruction_tokens,
            vocabulary=config.token_vocabulary,
        ),
        *([FeatureCacheProcessorStep.for_config(config)] if config.feature_cache else []),
        steps.to_device,
        normalize,
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=[steps.unnormalize, steps.to_cpu])
