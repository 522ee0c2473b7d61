"""YOLO11 person detection through ultralytics (the ``yolo`` extra; AGPL-3.0, so never in the core install).

Weights by path or name: a ``.pt`` file (``yolo11x.pt``, the paper's model, by default; it must already be on disk:
nothing is downloaded) or a model yaml such as ``yolo11n.yaml`` (random weights, built from the config, for tests).
``yolo_evt`` is YOLO11n trained from scratch on the simulator's renders (``refertrack-train-detector``), at 128 px.
Person class only, conf 0.1, imgsz 384, as the paper's deployment; ids from the shared ByteTrack
(``perception/tracking.py``, Apache-2.0), not ultralytics' tracker. ultralytics reads ``YOLO_OFFLINE`` and
``YOLO_AUTOINSTALL`` at import: both are forced here before it is imported, so it never reaches the network.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_refertrack.perception.detector import PixelPersonDetector
from lerobot_refertrack.perception.tracking import ByteTrackConfig

PERSON_CLASS = 0  # COCO "person" (and the only class of the render-trained model)
EVT_WEIGHTS = Path(__file__).parent / "weights" / "yolo11n_evt_track.pt"  # YOLO11n trained on evt_track renders


@dataclass
class YoloConfig:
    weights: str = "yolo11x.pt"  # .pt path/name (must exist locally) or a model yaml (random weights) [paper: yolo11x]
    conf: float = 0.1  # detection confidence threshold [paper: 0.1]
    iou: float = 0.7  # NMS IoU threshold (ultralytics' default)
    imgsz: int = 384  # inference size [paper: 384]
    device: str = "cpu"  # torch device of the detector
    max_det: int = 100  # detections kept per frame before the catalog's top-K
    tracker: ByteTrackConfig = field(default_factory=ByteTrackConfig)

    def __post_init__(self) -> None:
        if not self.weights:
            raise ValueError("weights must name a .pt file or a model yaml, got ''")
        if not 0.0 <= self.conf <= 1.0 or not 0.0 <= self.iou <= 1.0:
            raise ValueError(f"conf and iou must be in [0, 1], got {self.conf} and {self.iou}")
        if self.imgsz < 32 or self.imgsz % 32:
            raise ValueError(f"imgsz must be a multiple of 32 (YOLO's stride), >= 32; got {self.imgsz}")


def _offline_ultralytics():
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ["YOLO_AUTOINSTALL"] = "false"
    try:
        import ultralytics
    except ImportError as e:
        raise ImportError(
            "the 'yolo' detector needs ultralytics (AGPL-3.0), which is an extra: pip install "
            "'lerobot_policy_refertrack[yolo]' (keep opencv-python-headless 4.x: see README, Detectors)"
        ) from e
    return ultralytics


class YoloPersonDetector(PixelPersonDetector):
    """YOLO11 (person class) + ByteTrack."""

    def __init__(self, config: YoloConfig | None = None) -> None:
        self.config = config or YoloConfig()
        super().__init__(self.config.tracker)
        w = self.config.weights
        is_yaml = w.endswith((".yaml", ".yml"))
        if not is_yaml and not Path(w).is_file():
            raise FileNotFoundError(
                f"YOLO weights {w!r} not found on disk; nothing is downloaded here. Pass a local .pt path "
                "(e.g. --policy.detector=yolo:/models/yolo11x.pt) or a model yaml (yolo11n.yaml, random weights)"
            )
        self.model = _offline_ultralytics().YOLO(w)

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        bgr = np.ascontiguousarray(image[..., ::-1])  # ultralytics reads numpy frames as BGR (OpenCV's order)
        result = self.model.predict(
            bgr,
            classes=[PERSON_CLASS],
            conf=c.conf,
            iou=c.iou,
            imgsz=c.imgsz,
            device=c.device,
            max_det=c.max_det,
            verbose=False,
        )[0]
        boxes = result.boxes.xyxy.cpu().numpy().astype(np.float64).reshape(-1, 4)  # (N, 4) pixel xyxy
        scores = result.boxes.conf.cpu().numpy().astype(np.float64).reshape(-1)  # (N,)
        return boxes, scores
