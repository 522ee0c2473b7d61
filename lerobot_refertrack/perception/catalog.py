"""The candidate catalog: the top-K person boxes of one frame, normalized, padded to a fixed K.

Pure numpy. Used by the simulator, the data collector, the preprocessor's detector step and the WebSocket server, so
that every path builds the catalog the same way. Slot ``K`` (one past the last row) is the virtual ``<NO_EXIST>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Catalog:
    boxes: np.ndarray  # (K, 4) float32, normalized xyxy, zero rows are padding
    valid: np.ndarray  # (K,) float32 0/1
    track_id: np.ndarray  # (K,) int64, -1 for padding

    @property
    def num_slots(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def no_exist_slot(self) -> int:
        return self.num_slots

    def slot_of_track(self, track_id: int) -> int:
        """The row holding ``track_id``, or ``K`` (``<NO_EXIST>``) when it is not in the catalog."""
        hits = np.flatnonzero((self.track_id == track_id) & (self.valid > 0))
        return int(hits[0]) if hits.size else self.no_exist_slot


def validate_boxes(boxes: np.ndarray, name: str = "boxes") -> np.ndarray:
    """Checks an ``(N, 4)`` xyxy array: finite, x2 >= x1 and y2 >= y1. Returns it as float64."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4) xyxy, got {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"{name} row {int(np.flatnonzero(bad)[0])} is not finite: {arr[bad][0].tolist()}")
    inverted = (arr[:, 2] < arr[:, 0]) | (arr[:, 3] < arr[:, 1])
    if inverted.any():
        i = int(np.flatnonzero(inverted)[0])
        raise ValueError(f"{name} row {i} is inverted (expected x2 >= x1 and y2 >= y1): {arr[i].tolist()}")
    return arr


def build_catalog(
    boxes_px: np.ndarray,
    image_wh: tuple[int, int],
    num_slots: int,
    track_ids: np.ndarray | None = None,
) -> Catalog:
    """Keeps the ``num_slots`` largest boxes (by area, ties by input order), normalized to [0, 1] and clipped.

    boxes_px: (N, 4) pixel xyxy; more than ``num_slots`` boxes are cut to the largest, as the paper's code does.
    track_ids: (N,) tracker ids, or None for -1.
    """
    w, h = image_wh
    if w <= 0 or h <= 0:
        raise ValueError(f"image_wh must be positive, got {image_wh}")
    if num_slots < 1:
        raise ValueError(f"num_slots must be >= 1, got {num_slots}")
    arr = validate_boxes(boxes_px)
    ids = np.full(len(arr), -1, dtype=np.int64) if track_ids is None else np.asarray(track_ids, dtype=np.int64)
    if ids.shape != (len(arr),):
        raise ValueError(f"track_ids must have shape ({len(arr)},), got {ids.shape}")
    norm = arr / np.array([w, h, w, h], dtype=np.float64)
    norm = np.clip(norm, 0.0, 1.0)
    area = (norm[:, 2] - norm[:, 0]) * (norm[:, 3] - norm[:, 1])
    keep = np.argsort(-area, kind="stable")[:num_slots]
    out = np.zeros((num_slots, 4), dtype=np.float32)
    valid = np.zeros(num_slots, dtype=np.float32)
    tid = np.full(num_slots, -1, dtype=np.int64)
    out[: len(keep)] = norm[keep]
    valid[: len(keep)] = 1.0
    tid[: len(keep)] = ids[keep]
    return Catalog(boxes=out, valid=valid, track_id=tid)


def shuffle_catalog(catalog: Catalog, rng: np.random.Generator) -> Catalog:
    """Permutes all K rows (padding included), as the paper does in training, deterministically for ``rng``."""
    perm = rng.permutation(catalog.num_slots)
    return Catalog(boxes=catalog.boxes[perm], valid=catalog.valid[perm], track_id=catalog.track_id[perm])


def labeled_catalog(
    boxes_px: np.ndarray,
    track_ids: np.ndarray,
    sources: np.ndarray,
    target_id: int,
    image_wh: tuple[int, int],
    num_slots: int,
    rng: np.random.Generator | None = None,
) -> tuple[Catalog, int]:
    """The top-K catalog of one frame and the target's slot in it (``num_slots`` when absent).

    boxes_px (M, 4) pixel xyxy, track_ids (M,) tracker ids, sources (M,) the ground-truth person id behind each box
    (-1 for a false positive), target_id the target's person id. With ``rng`` the rows are shuffled
    (``shuffle_catalog``: the data collector's training catalogs); without, they keep ``build_catalog``'s order, so
    the catalog equals ``build_catalog(boxes_px, image_wh, num_slots, track_ids)`` (the env's).
    """
    rows = build_catalog(boxes_px, image_wh, num_slots, np.arange(len(boxes_px)))  # track_id holds the input row
    shuffled = rows if rng is None else shuffle_catalog(rows, rng)
    src_row = shuffled.track_id  # (K,) input row per slot, -1 padding
    real = src_row >= 0
    tid = np.full(num_slots, -1, dtype=np.int64)
    tid[real] = np.asarray(track_ids, dtype=np.int64)[src_row[real]]
    src = np.full(num_slots, -2, dtype=np.int64)  # (K,) gt id behind each slot; -1 false positive, -2 padding
    src[real] = np.asarray(sources, dtype=np.int64)[src_row[real]]
    hit = np.flatnonzero(src == target_id)
    slot = int(hit[0]) if hit.size else num_slots
    return Catalog(boxes=shuffled.boxes, valid=shuffled.valid, track_id=tid), slot
