"""A detector model of the simulator's ground truth: what a person detector plus ByteTrack would report.

The simulator knows every person's projected box and visible pixel count. A real detector (the paper uses YOLO11 with
ByteTrack) jitters boxes, misses small or occluded people, fires the odd false positive, and its tracker may switch
ids. This module reproduces those effects from the ground truth, seeded, with every knob in ``SimDetectorConfig``, so
that collected data and simulated evaluation see detector-like catalogs instead of perfect ones.

Interface (what the simulator calls)::

    det = SimDetector(SimDetectorConfig(image_width=W, image_height=H))
    det.set_image_size(W, H)                      # when built without the frame size (e.g. by an env factory)
    det.reset()                                   # at every episode start
    boxes_px, track_ids = det(gt_boxes_px, gt_ids, visible_px, rng)   # (M, 4) float64, (M,) int64
    det.last_sources                              # (M,) int64: the gt id behind each row, -1 for a false positive
    det.last_boxes, det.last_track_ids            # the last output again, for whoever did not make the call

Track ids come from the ``trackers`` package's ``ByteTrackTracker`` (Apache-2.0). A detection whose track is not yet
confirmed gets id -1, as ByteTrack reports it. Pure numpy (plus ``trackers``/``supervision``); no torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import supervision as sv
from trackers import ByteTrackTracker

from lerobot_refertrack.perception.catalog import validate_boxes

REFERENCE_AREA_PX = 384 * 384  # pixel thresholds below are given for a 384x384 image and scaled by image area


@dataclass
class SimDetectorConfig:
    image_width: int = 384  # width of the frames the boxes live in (px)
    image_height: int = 384  # height of the frames the boxes live in (px)
    # Box jitter, proportional to the box size.
    center_jitter_std: float = 0.03  # std of the box-center noise, as a fraction of box width / height
    size_jitter_std: float = 0.05  # std of the log-scale noise of box width / height
    # Misses: the detection probability is a product of linear ramps (0 below "min", 1 above "full").
    base_detect_prob: float = 0.98  # detection probability of a large, fully visible person
    min_visible_px: float = 120.0  # visible pixels (at 384x384) below which a person is never detected
    full_visible_px: float = 1200.0  # visible pixels (at 384x384) above which size causes no misses
    min_box_height_px: float = 12.0  # box height (at 384 px tall) below which a person is never detected
    full_box_height_px: float = 40.0  # box height (at 384 px tall) above which height causes no misses
    min_visible_fraction: float = 0.15  # visible px / box area below which a person is never detected (occlusion)
    full_visible_fraction: float = 0.5  # visible px / box area above which occlusion causes no misses
    # Confidence scores (ByteTrack splits high and low scores).
    conf_floor: float = 0.25  # confidence of a barely detectable person
    conf_noise_std: float = 0.08  # std of the confidence noise
    min_confidence: float = 0.1  # detections below this score are dropped (the paper's YOLO conf threshold)
    # False positives: person-shaped boxes at random places.
    false_positive_rate: float = 0.05  # expected false positives per frame (Poisson mean)
    fp_height_range: tuple[float, float] = (0.05, 0.4)  # false-positive box height, as a fraction of image height
    fp_aspect_range: tuple[float, float] = (0.3, 0.5)  # false-positive width / height
    fp_conf_range: tuple[float, float] = (0.1, 0.5)  # false-positive confidence (uniform)
    # ByteTrack (the ``trackers`` package's ByteTrackTracker arguments).
    frame_rate: float = 10.0  # frames per second of the stream (the data is 10 fps)
    lost_track_buffer: int = 30  # frames (at 30 fps, scaled by frame_rate) a lost track is kept for re-association
    track_activation_threshold: float = 0.5  # minimum confidence to start a new track
    minimum_consecutive_frames: int = 1  # frames before a track gets an id (before that its id is -1)
    minimum_iou_threshold: float = 0.1  # IoU needed to associate a detection to a track
    high_conf_det_threshold: float = 0.5  # confidence splitting ByteTrack's first and second association

    def __post_init__(self) -> None:
        if self.image_width < 1 or self.image_height < 1:
            raise ValueError(f"image size must be positive, got {self.image_width}x{self.image_height}")
        for name in ("center_jitter_std", "size_jitter_std", "conf_noise_std", "false_positive_rate"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.base_detect_prob <= 1.0:
            raise ValueError(f"base_detect_prob must be in [0, 1], got {self.base_detect_prob}")
        for lo, hi in (
            ("min_visible_px", "full_visible_px"),
            ("min_box_height_px", "full_box_height_px"),
            ("min_visible_fraction", "full_visible_fraction"),
        ):
            if getattr(self, hi) <= getattr(self, lo):
                raise ValueError(f"{hi} ({getattr(self, hi)}) must be > {lo} ({getattr(self, lo)})")
        for name in ("fp_height_range", "fp_aspect_range", "fp_conf_range"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)}")


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 at or below ``lo``, 1 at or above ``hi``, linear between."""
    return np.clip((x - lo) / (hi - lo), 0.0, 1.0)


def detect_probability(
    boxes_px: np.ndarray, visible_px: np.ndarray, config: SimDetectorConfig
) -> np.ndarray:  # (N,) in [0, 1]
    """The chance that each ground-truth person is detected, from its visible pixel count, box height and occlusion."""
    area_scale = config.image_width * config.image_height / REFERENCE_AREA_PX
    height_scale = config.image_height / 384.0
    heights = boxes_px[:, 3] - boxes_px[:, 1]  # (N,)
    areas = np.maximum((boxes_px[:, 2] - boxes_px[:, 0]) * heights, 1e-9)  # (N,)
    p_size = _ramp(visible_px, config.min_visible_px * area_scale, config.full_visible_px * area_scale)
    p_height = _ramp(heights, config.min_box_height_px * height_scale, config.full_box_height_px * height_scale)
    p_occ = _ramp(visible_px / areas, config.min_visible_fraction, config.full_visible_fraction)
    return config.base_detect_prob * p_size * p_height * p_occ


def jitter_boxes(boxes_px: np.ndarray, config: SimDetectorConfig, rng: np.random.Generator) -> np.ndarray:
    """Moves each box center and scales its size by noise proportional to the box size; clips to the image."""
    w = boxes_px[:, 2] - boxes_px[:, 0]  # (N,)
    h = boxes_px[:, 3] - boxes_px[:, 1]  # (N,)
    cx = (boxes_px[:, 0] + boxes_px[:, 2]) / 2 + rng.normal(0.0, config.center_jitter_std, len(w)) * w
    cy = (boxes_px[:, 1] + boxes_px[:, 3]) / 2 + rng.normal(0.0, config.center_jitter_std, len(h)) * h
    w = w * np.exp(rng.normal(0.0, config.size_jitter_std, len(w)))
    h = h * np.exp(rng.normal(0.0, config.size_jitter_std, len(h)))
    out = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)  # (N, 4)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, config.image_width)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, config.image_height)
    return out


def false_positive_boxes(config: SimDetectorConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A Poisson number of person-shaped boxes at random places, with low confidences: ((F, 4) px, (F,))."""
    n = int(rng.poisson(config.false_positive_rate))
    h = rng.uniform(*config.fp_height_range, n) * config.image_height  # (F,)
    w = np.minimum(h * rng.uniform(*config.fp_aspect_range, n), config.image_width)  # (F,)
    x1 = rng.uniform(0.0, 1.0, n) * (config.image_width - w)
    y1 = rng.uniform(0.0, 1.0, n) * (config.image_height - h)
    conf = rng.uniform(*config.fp_conf_range, n)
    return np.stack([x1, y1, x1 + w, y1 + h], axis=1).reshape(n, 4), conf


class SimDetector:
    """Ground truth in, detector + ByteTrack output out. Call ``reset()`` at the start of every episode."""

    def __init__(self, config: SimDetectorConfig | None = None) -> None:
        self.config = config or SimDetectorConfig()
        self.last_sources = np.zeros(0, dtype=np.int64)  # (M,) gt id of each row of the last output, -1 for an FP
        self.last_confidence = np.zeros(0, dtype=np.float64)  # (M,) detection score of each row of the last output
        self.last_boxes = np.zeros((0, 4), dtype=np.float64)  # (M, 4) the last output's boxes (px xyxy)
        self.last_track_ids = np.zeros(0, dtype=np.int64)  # (M,) the last output's track ids
        self._tracker = self._make_tracker()

    def _make_tracker(self) -> ByteTrackTracker:
        c = self.config
        return ByteTrackTracker(
            lost_track_buffer=c.lost_track_buffer,
            frame_rate=c.frame_rate,
            track_activation_threshold=c.track_activation_threshold,
            minimum_consecutive_frames=c.minimum_consecutive_frames,
            minimum_iou_threshold=c.minimum_iou_threshold,
            high_conf_det_threshold=c.high_conf_det_threshold,
        )

    def set_image_size(self, width: int, height: int) -> None:
        """Adopts the frame size of the env that calls it (the call itself does not carry it): the pixel thresholds
        scale with it and false positives are placed inside it."""
        self.config = SimDetectorConfig(
            **{**self.config.__dict__, "image_width": int(width), "image_height": int(height)}
        )

    def reset(self) -> None:
        """Forgets every track and restarts ids at the tracker's first id: one call per episode."""
        self._tracker.reset()
        self.last_sources = np.zeros(0, dtype=np.int64)
        self.last_confidence = np.zeros(0, dtype=np.float64)
        self.last_boxes = np.zeros((0, 4), dtype=np.float64)
        self.last_track_ids = np.zeros(0, dtype=np.int64)

    def __call__(
        self,
        gt_boxes_px: np.ndarray,
        gt_ids: np.ndarray,
        visible_px: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (N, 4) gt pixel xyxy, (N,) gt ids, (N,) visible pixel counts -> ((M, 4) px xyxy, (M,) ids)."""
        c = self.config
        boxes = validate_boxes(gt_boxes_px, "gt_boxes_px")  # (N, 4)
        n = len(boxes)
        ids = np.asarray(gt_ids, dtype=np.int64).reshape(-1)
        vis = np.asarray(visible_px, dtype=np.float64).reshape(-1)
        if ids.shape != (n,):
            raise ValueError(f"gt_ids must have shape ({n},) to match gt_boxes_px, got {np.shape(gt_ids)}")
        if vis.shape != (n,):
            raise ValueError(f"visible_px must have shape ({n},) to match gt_boxes_px, got {np.shape(visible_px)}")
        if n and (not np.isfinite(vis).all() or (vis < 0).any()):
            raise ValueError(f"visible_px must be finite and >= 0, got {vis.tolist()}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")

        # Every random draw happens for every person, so one person's outcome does not shift another's noise.
        p_det = detect_probability(boxes, vis, c)  # (N,)
        hit = rng.uniform(0.0, 1.0, n) < p_det  # (N,)
        jittered = jitter_boxes(boxes, c, rng)  # (N, 4)
        conf = np.clip(c.conf_floor + (1.0 - c.conf_floor) * p_det + rng.normal(0.0, c.conf_noise_std, n), 0.0, 1.0)
        fp_boxes, fp_conf = false_positive_boxes(c, rng)  # (F, 4), (F,)

        keep = hit & (conf >= c.min_confidence) & (jittered[:, 2] > jittered[:, 0]) & (jittered[:, 3] > jittered[:, 1])
        fp_keep = fp_conf >= c.min_confidence
        all_boxes = np.concatenate([jittered[keep], fp_boxes[fp_keep]], axis=0)  # (M', 4)
        all_conf = np.concatenate([conf[keep], fp_conf[fp_keep]])  # (M',)
        sources = np.concatenate([ids[keep], np.full(int(fp_keep.sum()), -1, dtype=np.int64)])  # (M',)

        dets = sv.Detections(
            xyxy=all_boxes.astype(np.float32).reshape(-1, 4),
            confidence=all_conf.astype(np.float32),
            class_id=np.zeros(len(all_boxes), dtype=int),
            data={"source": sources},
        )
        tracked = self._tracker.update(dets)
        out_boxes = np.asarray(tracked.xyxy, dtype=np.float64).reshape(-1, 4)
        track_ids = np.asarray(tracked.tracker_id, dtype=np.int64).reshape(-1)
        if len(out_boxes):
            self.last_sources = np.asarray(tracked.data["source"], dtype=np.int64).reshape(-1)
            self.last_confidence = np.asarray(tracked.confidence, dtype=np.float64).reshape(-1)
        else:
            self.last_sources = np.zeros(0, dtype=np.int64)
            self.last_confidence = np.zeros(0, dtype=np.float64)
        self.last_boxes, self.last_track_ids = out_boxes, track_ids
        return out_boxes, track_ids
