"""Free space per image column from the current frame's feature map: an auxiliary head and its loss (ours).

The label (``schema.FREE_SPACE_KEY``, ``sim/free_space.py``) is the free floor along each image column's bearing, in
metres, clipped at ``free_space_range_m``. The head keeps the map's rows (near floor at the bottom, far at the top) and
reads each column on its own: conv 1x1 to a few channels, rows average-pooled to a fixed count (any encoder's grid),
then one linear map shared by the columns over (channels x rows), a sigmoid scaled to the range. With
``free_space_to_planner`` its prediction (detached, in [0, 1] of the range) also reaches the planner, so what the frame
shows of the way ahead is an input of the turn, not only a shaping of the features.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class FreeSpaceHead(nn.Module):
    """(B, C, g, g) feature map -> (B, F) free space in [0, 1] of the range, left to right."""

    def __init__(self, channels: int, rows: int, columns: int, hidden: int):
        super().__init__()
        self.rows, self.columns = rows, columns
        self.reduce = nn.Sequential(nn.Conv2d(channels, hidden, 1), nn.GELU())
        self.read = nn.Linear(hidden * rows, 1)  # over (hidden channels x rows) of one column

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        x = self.reduce(fmap.float())  # (B, h, g, g)
        x = F.adaptive_avg_pool2d(x, (self.rows, x.shape[-1]))  # (B, h, rows, g)
        b, h, rows, cols = x.shape
        x = x.permute(0, 3, 1, 2).reshape(b, cols, h * rows)  # (B, g cols, h*rows)
        out = self.read(x).squeeze(-1)  # (B, g cols)
        if cols != self.columns:  # the label's columns differ from the map's: resample left to right
            out = F.interpolate(out.unsqueeze(1), size=self.columns, mode="linear", align_corners=False).squeeze(1)
        return torch.sigmoid(out)  # (B, F) in [0, 1]


def free_space_loss(pred: torch.Tensor, label_m: torch.Tensor, rows: torch.Tensor, range_m: float) -> torch.Tensor:
    """Smooth-L1 between (B, F) predictions in [0, 1] and (B, F) labels in metres / ``range_m``, over the ``rows``
    (B,) bool and the known columns (label >= 0; Refer-QA rows are -1); 0 when none are."""
    known = (label_m >= 0) & rows.unsqueeze(1)  # (B, F)
    if not known.any():
        return pred.sum() * 0.0
    target = (label_m / range_m).clamp(0.0, 1.0)
    return F.smooth_l1_loss(pred[known], target[known], beta=0.1)
