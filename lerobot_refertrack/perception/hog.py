"""OpenCV's HOG + linear SVM people detector (Dalal & Triggs), from opencv-python-headless: nothing to download.

Its window is 64x128 px, so a frame is first upscaled until its shorter side is ``min_side_px`` (small people at
128 px are otherwise below the window). The SVM margin ``w`` becomes a score in [0, 1] through a logistic,
``1 / (1 + exp(-score_gain * (w - score_offset)))``, for ByteTrack's high/low split.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from lerobot_refertrack.perception.detector import PixelPersonDetector
from lerobot_refertrack.perception.tracking import ByteTrackConfig


@dataclass
class HogConfig:
    min_side_px: int = 384  # the frame is upscaled until its shorter side is at least this (never downscaled)
    win_stride: int = 8  # sliding-window step in pixels (of the upscaled frame)
    padding: int = 16  # padding around the frame for windows at the border (px)
    scale: float = 1.05  # pyramid scale step
    hit_threshold: float = 0.0  # minimum SVM margin of a window
    group_threshold: int = 2  # OpenCV's rectangle grouping: windows needed to keep a detection
    score_gain: float = 2.0  # logistic slope from SVM margin to score
    score_offset: float = 0.0  # SVM margin that maps to score 0.5
    min_score: float = 0.1  # detections scoring below this are dropped (the paper's YOLO conf threshold)
    tracker: ByteTrackConfig = field(default_factory=ByteTrackConfig)

    def __post_init__(self) -> None:
        if self.min_side_px < 1 or self.win_stride < 1 or self.padding < 0 or self.group_threshold < 0:
            raise ValueError(
                f"min_side_px and win_stride must be >= 1, padding and group_threshold >= 0; got {self.min_side_px}, "
                f"{self.win_stride}, {self.padding}, {self.group_threshold}"
            )
        if self.scale <= 1.0:
            raise ValueError(f"scale must be > 1 (the pyramid step), got {self.scale}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score must be in [0, 1], got {self.min_score}")


class HogPersonDetector(PixelPersonDetector):
    """HOG people detector + ByteTrack."""

    def __init__(self, config: HogConfig | None = None) -> None:
        self.config = config or HogConfig()
        super().__init__(self.config.tracker)
        if not hasattr(cv2, "HOGDescriptor"):
            raise RuntimeError(
                f"OpenCV {cv2.__version__} has no HOGDescriptor (OpenCV 5 removed it); install "
                "opencv-python-headless>=4.9,<5"
            )
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        h, w = image.shape[:2]
        up = max(1.0, c.min_side_px / min(h, w))
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if up > 1.0:
            gray = cv2.resize(gray, (round(w * up), round(h * up)), interpolation=cv2.INTER_LINEAR)
        rects, weights = self._hog.detectMultiScale(
            gray,
            hitThreshold=c.hit_threshold,
            winStride=(c.win_stride, c.win_stride),
            padding=(c.padding, c.padding),
            scale=c.scale,
            groupThreshold=c.group_threshold,
        )
        rects = np.asarray(rects, dtype=np.float64).reshape(-1, 4)  # (N, 4) x, y, w, h in the upscaled frame
        margin = np.asarray(weights, dtype=np.float64).reshape(-1)  # (N,)
        boxes = np.concatenate([rects[:, :2], rects[:, :2] + rects[:, 2:]], axis=1) / up  # (N, 4) xyxy, frame px
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0.0, w)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0.0, h)
        scores = 1.0 / (1.0 + np.exp(-c.score_gain * (margin - c.score_offset)))
        keep = (scores >= c.min_score) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        return boxes[keep], scores[keep]
