"""Input checks shared by the processor and the policy: bad input fails here with a message naming the value.

Documented handling (not errors): an empty catalog (no valid rows) leaves only ``<NO_EXIST>`` to choose; more than K
boxes are cut to the K largest by the processor (``perception.catalog.build_catalog`` rules).
"""

from __future__ import annotations

import torch

BOX_TOLERANCE = 1e-4  # normalized boxes may exceed [0, 1] by this much (rounding) before it is an error


def check_catalog(boxes: torch.Tensor, valid: torch.Tensor, num_slots: int, key: str = "catalog") -> None:
    """boxes (..., K, 4) normalized xyxy, valid (..., K) 0/1: finite, not inverted, in [0, 1], K == num_slots."""
    if boxes.shape[-1] != 4 or boxes.dim() < 2:
        raise ValueError(
            f"{key} boxes must be rows of shape (..., K, 4), got {tuple(boxes.shape)} (the dataset's flat (4K,) "
            "catalog becomes rows in the refertrack preprocessor: pass the batch through it)"
        )
    if boxes.shape[-2] != num_slots:
        raise ValueError(
            f"{key} has {boxes.shape[-2]} rows, expected num_slots={num_slots} "
            "(build it with perception.catalog.build_catalog, or pass it through the refertrack preprocessor)"
        )
    if valid.shape != boxes.shape[:-1]:
        raise ValueError(f"{key} valid mask has shape {tuple(valid.shape)}, expected {tuple(boxes.shape[:-1])}")
    if not torch.isfinite(valid).all() or not ((valid == 0) | (valid == 1)).all():
        raise ValueError(f"{key} valid mask must be 0/1, got values {torch.unique(valid).tolist()}")
    if not torch.isfinite(boxes).all():
        idx = (~torch.isfinite(boxes)).any(-1).nonzero()[0].tolist()
        raise ValueError(f"{key} box at index {idx} is not finite: {boxes[tuple(idx)].tolist()}")
    real = valid > 0
    inverted = real & ((boxes[..., 2] < boxes[..., 0]) | (boxes[..., 3] < boxes[..., 1]))
    if inverted.any():
        idx = inverted.nonzero()[0].tolist()
        raise ValueError(
            f"{key} box at index {idx} is inverted (expected x2 >= x1 and y2 >= y1): {boxes[tuple(idx)].tolist()}"
        )
    out = real & ((boxes < -BOX_TOLERANCE) | (boxes > 1 + BOX_TOLERANCE)).any(-1)
    if out.any():
        idx = out.nonzero()[0].tolist()
        raise ValueError(
            f"{key} box at index {idx} is not normalized to [0, 1] (pixel coordinates?): {boxes[tuple(idx)].tolist()}"
        )


def check_finite(x: torch.Tensor, key: str) -> None:
    if not torch.isfinite(x).all():
        raise ValueError(f"{key} contains NaN or inf values (shape {tuple(x.shape)})")


def target_box_of(batch: dict, b: int, key: str, why: str, hint: str = "") -> torch.Tensor:
    """The batch's ground-truth target box under ``key`` as (B, 4), checked: present, (B, 4) (or (4,) for one row),
    finite, normalized (zeros = not seen). ``why`` names what needs it and ``hint`` where it comes from, for the
    error."""
    if key not in batch:
        raise ValueError(f"{why} needs {key!r} in the batch (the target's catalog box{hint}), got keys {sorted(batch)}")
    box = torch.as_tensor(batch[key]).float()
    if box.shape == (4,) and b == 1:
        box = box.unsqueeze(0)
    if box.shape != (b, 4):
        raise ValueError(f"{key} must be (B, 4) = ({b}, 4) normalized xyxy, got {tuple(box.shape)}")
    check_catalog(box.unsqueeze(1), (box.abs().sum(-1, keepdim=True) > 0).float(), 1, key)
    return box
