"""Detection quality against ground truth: greedy IoU matching, recall and precision (pure numpy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4), (M, 4) xyxy -> (N, M) IoU."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0.0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0.0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0.0, None).prod(-1)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def greedy_matches(pred: np.ndarray, gt: np.ndarray, min_iou: float) -> list[tuple[int, int]]:
    """Pairs (pred row, gt row), best IoU first, each row used once, IoU >= min_iou."""
    iou = iou_matrix(pred, gt)
    pairs: list[tuple[int, int]] = []
    if iou.size == 0:
        return pairs
    order = np.dstack(np.unravel_index(np.argsort(-iou, axis=None), iou.shape))[0]
    used_p, used_g = set(), set()
    for p, g in order:
        if iou[p, g] < min_iou:
            break
        if p in used_p or g in used_g:
            continue
        used_p.add(int(p))
        used_g.add(int(g))
        pairs.append((int(p), int(g)))
    return pairs


@dataclass
class DetectionCounts:
    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, min_iou: float) -> None:
        m = len(greedy_matches(pred, gt, min_iou))
        self.true_positives += m
        self.false_positives += len(pred) - m
        self.false_negatives += len(gt) - m

    @property
    def recall(self) -> float:
        n = self.true_positives + self.false_negatives
        return self.true_positives / n if n else float("nan")

    @property
    def precision(self) -> float:
        n = self.true_positives + self.false_positives
        return self.true_positives / n if n else float("nan")
