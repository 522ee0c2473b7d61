"""ByteTrack ids for person detections: the ``trackers`` package's ``ByteTrackTracker`` (Apache-2.0), configured once.

Every pixel detector (HOG, YOLO11) hands its boxes and scores to one ``PersonTracker``; ``reset()`` starts a new
episode (ids restart, lost tracks are forgotten). A detection whose track is not yet confirmed gets id -1, as
ByteTrack reports it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import supervision as sv
from trackers import ByteTrackTracker

from lerobot_refertrack.perception.catalog import validate_boxes


@dataclass
class ByteTrackConfig:
    frame_rate: float = 10.0  # frames per second of the stream (EVT-Bench and the data: 10 Hz)
    lost_track_buffer: int = 30  # frames (at 30 fps, scaled by frame_rate) a lost track is kept for re-association
    track_activation_threshold: float = 0.25  # minimum confidence to start a new track
    minimum_consecutive_frames: int = 1  # frames before a track gets an id (before that its id is -1)
    minimum_iou_threshold: float = 0.1  # IoU needed to associate a detection to a track
    high_conf_det_threshold: float = 0.5  # confidence splitting ByteTrack's first and second association

    def __post_init__(self) -> None:
        if self.frame_rate <= 0:
            raise ValueError(f"frame_rate must be > 0, got {self.frame_rate}")
        if self.lost_track_buffer < 0 or self.minimum_consecutive_frames < 1:
            raise ValueError(
                f"lost_track_buffer must be >= 0 and minimum_consecutive_frames >= 1, got "
                f"{self.lost_track_buffer} and {self.minimum_consecutive_frames}"
            )
        for name in ("track_activation_threshold", "minimum_iou_threshold", "high_conf_det_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


class PersonTracker:
    """Boxes + scores of one frame in, the tracked boxes and their ids out."""

    def __init__(self, config: ByteTrackConfig | None = None) -> None:
        self.config = config or ByteTrackConfig()
        c = self.config
        self._tracker = ByteTrackTracker(
            lost_track_buffer=c.lost_track_buffer,
            frame_rate=c.frame_rate,
            track_activation_threshold=c.track_activation_threshold,
            minimum_consecutive_frames=c.minimum_consecutive_frames,
            minimum_iou_threshold=c.minimum_iou_threshold,
            high_conf_det_threshold=c.high_conf_det_threshold,
        )

    def reset(self) -> None:
        """Forgets every track; ids restart. One call per episode."""
        self._tracker.reset()

    def update(self, boxes_px: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 4) pixel xyxy, (N,) scores in [0, 1] -> ((M, 4) boxes, (M,) int64 ids, (M,) scores) of this frame."""
        boxes = validate_boxes(boxes_px, "boxes_px")
        conf = np.asarray(scores, dtype=np.float64).reshape(-1)
        if conf.shape != (len(boxes),):
            raise ValueError(f"scores must have shape ({len(boxes)},) to match boxes_px, got {np.shape(scores)}")
        if len(conf) and (not np.isfinite(conf).all() or conf.min() < 0 or conf.max() > 1):
            raise ValueError(f"scores must be finite and in [0, 1], got {conf.tolist()}")
        dets = sv.Detections(
            xyxy=boxes.astype(np.float32).reshape(-1, 4),
            confidence=conf.astype(np.float32),
            class_id=np.zeros(len(boxes), dtype=int),
        )
        out = self._tracker.update(dets)
        tracked = np.asarray(out.xyxy, dtype=np.float64).reshape(-1, 4)
        ids = np.asarray(out.tracker_id, dtype=np.int64).reshape(-1)
        conf_out = np.asarray(out.confidence, dtype=np.float64).reshape(-1) if len(tracked) else np.zeros(0)
        return tracked, ids, conf_out
