"""One person-detector interface: pixels (or the simulator's ground truth) in, tracked boxes out.

    det = make_detector("hog")                       # or "yolo", "yolo:path/to/yolo11n.pt", "sim"
    det.reset()                                      # at every episode start: the tracker forgets its tracks
    out = det(image)                                 # (H, W, 3) uint8 RGB -> TrackedBoxes
    out.boxes_px, out.track_ids, out.scores          # (M, 4) float64 pixel xyxy, (M,) int64 (-1 unconfirmed), (M,)

Three implementations:
- ``hog``: OpenCV's HOG people detector (``perception/hog.py``); nothing to download.
- ``yolo``: YOLO11 through ultralytics (``perception/yolo.py``, the ``yolo`` extra, AGPL), person class only.
- ``sim``: the simulator's detector model of its ground truth (``perception/sim_detector.py``). It cannot see pixels:
  it is called with ``ground_truth=`` and serves the env (``--env.detector=sim``), never a camera.
The two pixel detectors get their ids from the same ByteTrack (``perception/tracking.py``).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from lerobot_refertrack.perception.tracking import ByteTrackConfig, PersonTracker

DETECTOR_NAMES = ("hog", "yolo", "yolo_evt", "sim")
PIXEL_DETECTORS = ("hog", "yolo", "yolo_evt")  # "yolo" or "yolo:<weights path or name>[@imgsz]"


@dataclass(frozen=True)
class TrackedBoxes:
    boxes_px: np.ndarray  # (M, 4) float64 pixel xyxy
    track_ids: np.ndarray  # (M,) int64, -1 while a track is unconfirmed
    scores: np.ndarray  # (M,) float64 detection confidence in [0, 1]


@dataclass(frozen=True)
class GroundTruth:
    """What the simulator knows about one frame (``sim.state.Detections``), for the ``sim`` detector model."""

    boxes_px: np.ndarray  # (N, 4) pixel xyxy of the visible pixels
    ids: np.ndarray  # (N,) person ids
    visible_px: np.ndarray  # (N,) visible pixel counts
    rng: np.random.Generator  # the noise source of this episode


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """An (H, W, 3) uint8 RGB frame, or ValueError naming what arrived."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"{name} must be an (H, W, 3) uint8 RGB array, got shape {arr.shape} dtype {arr.dtype}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} is empty: shape {arr.shape}")
    return arr


class PersonDetector(abc.ABC):
    """Detects and tracks people in one frame. ``reset()`` once per episode."""

    needs_ground_truth: bool = False

    @abc.abstractmethod
    def reset(self) -> None: ...

    @abc.abstractmethod
    def __call__(self, image: np.ndarray | None, ground_truth: GroundTruth | None = None) -> TrackedBoxes: ...


class PixelPersonDetector(PersonDetector):
    """A pixel detector (``detect(image) -> (boxes_px, scores)``) followed by ByteTrack."""

    def __init__(self, tracker: ByteTrackConfig | None = None) -> None:
        self.tracker = PersonTracker(tracker)

    @abc.abstractmethod
    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB -> ((N, 4) pixel xyxy, (N,) scores in [0, 1]) of the people in it, untracked."""

    def reset(self) -> None:
        self.tracker.reset()

    def __call__(self, image: np.ndarray | None, ground_truth: GroundTruth | None = None) -> TrackedBoxes:
        if image is None:
            raise ValueError(f"{type(self).__name__} detects from pixels: pass the (H, W, 3) uint8 frame")
        boxes, scores = self.detect(check_image(image))
        tracked, ids, conf = self.tracker.update(boxes, scores)
        return TrackedBoxes(tracked, ids, conf)


class SimModelDetector(PersonDetector):
    """The simulator's detector model behind the common interface: ground truth in, detector-like output out."""

    needs_ground_truth = True

    def __init__(self, image_size: int = 384, **config) -> None:
        from lerobot_refertrack.perception.sim_detector import SimDetector, SimDetectorConfig

        self.model = SimDetector(SimDetectorConfig(image_width=image_size, image_height=image_size, **config))

    def reset(self) -> None:
        self.model.reset()

    def __call__(self, image: np.ndarray | None, ground_truth: GroundTruth | None = None) -> TrackedBoxes:
        if ground_truth is None:
            raise ValueError(
                "the 'sim' detector models the simulator's ground truth and cannot see pixels: pass ground_truth=, "
                "or use a pixel detector ('hog', 'yolo') on camera frames"
            )
        if image is not None:
            h, w = check_image(image).shape[:2]
            if (w, h) != (self.model.config.image_width, self.model.config.image_height):
                self.model.set_image_size(w, h)
        gt = ground_truth
        boxes, ids = self.model(gt.boxes_px, gt.ids, gt.visible_px, gt.rng)
        return TrackedBoxes(boxes, ids, self.model.last_confidence.copy())


def check_detector_spec(spec: str, field: str = "detector") -> str:
    """``"none"`` or a pixel detector spec; ``"sim"`` is refused (it needs the simulator's ground truth)."""
    name = spec.partition(":")[0] if isinstance(spec, str) else None
    if spec == "none" or name in PIXEL_DETECTORS:
        return spec
    hint = " ('sim' models the simulator's ground truth and cannot see pixels: use --env.detector=sim)"
    raise ValueError(
        f"{field} must be 'none', 'hog', 'yolo', 'yolo:<weights>[@imgsz]' or 'yolo_evt', got {spec!r}"
        + (hint if spec == "sim" else "")
    )


def make_detector(spec: str, image_size: int = 384) -> PersonDetector:
    """``"hog"``, ``"yolo"`` (yolo11x.pt), ``"yolo:<weights path or name>[@imgsz]"``, ``"yolo_evt"`` (YOLO11n trained on
    the simulator's renders, shipped in ``perception/weights/``) or ``"sim"`` -> a PersonDetector."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"detector must be one of {list(DETECTOR_NAMES)} (or 'yolo:<weights>'), got {spec!r}")
    name, _, arg = spec.partition(":")
    if name == "hog":
        from lerobot_refertrack.perception.hog import HogPersonDetector

        if arg:
            raise ValueError(f"the 'hog' detector takes no argument, got {spec!r}")
        return HogPersonDetector()
    if name in ("yolo", "yolo_evt"):
        from lerobot_refertrack.perception.yolo import EVT_WEIGHTS, YoloConfig, YoloPersonDetector

        if name == "yolo_evt":
            if arg:
                raise ValueError(f"the 'yolo_evt' detector takes no argument, got {spec!r}")
            # conf 0.4, not the paper's 0.1: chosen on val episodes 0-9 (README, "Detectors on the simulator's pixels")
            return YoloPersonDetector(YoloConfig(weights=str(EVT_WEIGHTS), imgsz=128, conf=0.4))
        weights, _, imgsz = arg.rpartition("@") if "@" in arg else (arg, "", "")
        kwargs = {"weights": weights} if weights else {}
        if imgsz:
            if not imgsz.isdigit():
                raise ValueError(f"the image size after '@' must be an integer, got {spec!r}")
            kwargs["imgsz"] = int(imgsz)
        return YoloPersonDetector(YoloConfig(**kwargs))
    if name == "sim":
        return SimModelDetector(image_size=image_size)
    raise ValueError(f"unknown detector {spec!r}; expected one of {list(DETECTOR_NAMES)} or 'yolo:<weights>'")
