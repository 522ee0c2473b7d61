"""The detector step of the refertrack preprocessor: builds ``observation.catalog.*`` from the front camera.

LeRobot's ``lerobot-rollout`` passes a robot's cameras and ``.pos``/``.vel`` floats only, and the WebSocket server
receives only frames, so the catalog must be computed inside the saved preprocessor. This step runs a pixel detector
(``perception.detector``: ``hog`` or ``yolo[:weights]``) with one ByteTrack per batch row and builds the catalog with
``perception.catalog.build_catalog`` (top-K by area, normalized, padded), exactly as the simulator's catalog is built.

It acts when the observation has no catalog (a robot, the server), or always with ``replace_catalog=True`` (scoring
a pixel detector in the simulator, whose env emits its own catalog). Chosen by ``RefertrackConfig.detector``; saved
with the pipeline under ``refertrack_detector_processor``, so a checkpoint reloads the same detector. The trackers
restart on ``reset()`` (``lerobot-rollout`` resets the preprocessor at each episode).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from lerobot_refertrack import schema
from lerobot_refertrack.perception.catalog import build_catalog
from lerobot_refertrack.perception.detector import PixelPersonDetector, check_detector_spec, make_detector
from lerobot_refertrack.perception.tracking import PersonTracker

DETECTOR_STEP_NAME = "refertrack_detector_processor"


def frame_to_uint8(image: torch.Tensor) -> np.ndarray:
    """(3, H, W) float in [0, 1] (LeRobot's image convention) -> (H, W, 3) uint8 RGB, exact for x = k / 255."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"{schema.IMAGE_KEY} rows must be (3, H, W), got {tuple(image.shape)}")
    return (image.detach().float().cpu().clamp(0, 1) * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()


def detect_catalog(
    detector: PixelPersonDetector, tracker: PersonTracker, image: np.ndarray, num_slots: int
) -> dict[str, np.ndarray]:
    """One (H, W, 3) uint8 frame -> the catalog arrays ((K, 4), (K,), (K,)) of the schema keys."""
    boxes, scores = detector.detect(image)
    tracked, ids, _ = tracker.update(boxes, scores)
    h, w = image.shape[:2]
    cat = build_catalog(tracked, (w, h), num_slots, ids)
    return {
        schema.CATALOG_BOXES_KEY: cat.boxes,
        schema.CATALOG_VALID_KEY: cat.valid,
        schema.CATALOG_TRACK_ID_KEY: cat.track_id,
    }


@dataclass
@ProcessorStepRegistry.register(name=DETECTOR_STEP_NAME)
class RefertrackDetectorProcessorStep(ObservationProcessorStep):
    """Fills the catalog from ``observation.images.front`` with a pixel detector + one ByteTrack per batch row."""

    detector: str = "hog"  # "hog", "yolo" or "yolo:<weights>"
    num_slots: int = 20  # K
    replace_catalog: bool = False  # True: detect even when the observation already has a catalog

    def __post_init__(self) -> None:
        check_detector_spec(self.detector)
        if self.detector == "none":
            raise ValueError(
                "the detector step needs a pixel detector ('hog', 'yolo_evt', 'yolo[:<weights>[@imgsz]]'), got 'none'"
            )
        if self.num_slots < 1:
            raise ValueError(f"num_slots must be >= 1, got {self.num_slots}")
        self._detector = make_detector(self.detector)
        self._trackers: list[PersonTracker] = []

    def reset(self) -> None:
        """New episode: every row's tracker forgets its tracks."""
        for t in self._trackers:
            t.reset()

    def observation(self, observation: dict) -> dict:
        if schema.CATALOG_BOXES_KEY in observation and not self.replace_catalog:
            return observation
        if schema.IMAGE_KEY not in observation:
            raise ValueError(
                f"the detector step needs {schema.IMAGE_KEY!r} to build the catalog; got {list(observation)}"
            )
        images = observation[schema.IMAGE_KEY]
        images = images if isinstance(images, torch.Tensor) else torch.as_tensor(np.asarray(images))
        if images.dim() == 3:
            images = images.unsqueeze(0)
        if images.dim() != 4:
            raise ValueError(
                f"the detector step runs on one frame per row, (B, 3, H, W); got {tuple(images.shape)} "
                "(training windows carry their catalog)"
            )
        b = images.shape[0]
        while len(self._trackers) < b:
            self._trackers.append(PersonTracker(self._detector.tracker.config))
        rows = [
            detect_catalog(self._detector, self._trackers[i], frame_to_uint8(images[i]), self.num_slots)
            for i in range(b)
        ]
        obs = dict(observation)
        for key in (schema.CATALOG_BOXES_KEY, schema.CATALOG_VALID_KEY, schema.CATALOG_TRACK_ID_KEY):
            obs[key] = torch.as_tensor(np.stack([r[key] for r in rows]), device=images.device)
        return obs

    def get_config(self) -> dict[str, Any]:
        return {"detector": self.detector, "num_slots": self.num_slots, "replace_catalog": self.replace_catalog}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def detector_steps(config) -> list[RefertrackDetectorProcessorStep]:
    """The detector step chosen by ``RefertrackConfig.detector`` (none for ``"none"``), for the processor factory."""
    if config.detector == "none":
        return []
    return [RefertrackDetectorProcessorStep(detector=config.detector, num_slots=config.num_slots)]


def use_pixel_detector(policy, preprocessor, detector: str, num_slots: int) -> RefertrackDetectorProcessorStep:
    """Makes a loaded preprocessor build every catalog from pixels with ``detector`` (replacing an env's catalog).

    For scoring a pixel detector in the simulator (``refertrack-eval --pixel-detector``), where the env emits its own
    catalog. The step is replaced, or inserted before the catalog step. LeRobot's eval resets the policy at each
    rollout but not the preprocessor, so ``policy.reset`` is chained to reset the step's trackers too.
    """
    from lerobot_refertrack.policy.processor_refertrack import RefertrackCatalogProcessorStep

    step = RefertrackDetectorProcessorStep(detector=detector, num_slots=num_slots, replace_catalog=True)
    steps = preprocessor.steps
    old = [i for i, s in enumerate(steps) if isinstance(s, RefertrackDetectorProcessorStep)]
    if old:
        steps[old[0]] = step
    else:
        at = next((i for i, s in enumerate(steps) if isinstance(s, RefertrackCatalogProcessorStep)), None)
        if at is None:
            raise ValueError("the preprocessor has no refertrack_catalog_processor: is it a refertrack checkpoint's?")
        steps.insert(at, step)
    policy_reset = policy.reset

    def reset() -> None:
        policy_reset()
        step.reset()

    policy.reset = reset
    return step
