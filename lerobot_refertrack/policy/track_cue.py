"""The track cue (ours, ``track_cue``): how each catalog row matches the last box the policy referred to.

The TVBI history carries the referred boxes as indicators on the history frames; to use them for "the same person as
a moment ago" the LLM has to compare a history token's box with every catalog row, and the tiny one does not learn
that: on policy-driven crossing frames, zeroing the history moves its refer accuracy by less than 0.05 and it picks the
most central box instead. The cue hands it that comparison per row, as a tracker's association would: the IoU with the
latest seen history box, the offset of the centres, the ratio of the heights, and how many frames ago that box was
seen; all zeros when no history box is seen. An MLP of it, zero-initialised (a checkpoint without it loads and answers
as before), is added to the row's box token. The history boxes are the labels in training (with the wrong targets
and blanked histories of ``wrong_target_rate`` and ``history_dropout``) and the policy's own referrals in closed loop,
as for TVBI itself.
"""

from __future__ import annotations

import torch
from torch import nn

NUM_FEATURES = 6  # seen, IoU, dcx, dcy, log height ratio, age


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of xyxy boxes, broadcast over the leading dims: (..., 4), (..., 4) -> (...)."""
    lt = torch.maximum(a[..., :2], b[..., :2])
    rb = torch.minimum(a[..., 2:], b[..., 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area = lambda x: (x[..., 2:] - x[..., :2]).clamp(min=0).prod(-1)  # noqa: E731
    return inter / (area(a) + area(b) - inter).clamp(min=1e-9)


def latest_seen(hist_boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """hist_boxes (B, T, 4), oldest first, zeros = not seen -> the latest seen box (B, 4), seen (B,) bool, and its age
    (B,) in frames before the current one (1 = the previous frame; 0 where none is seen)."""
    t = hist_boxes.shape[1]
    seen_t = hist_boxes.abs().sum(-1) > 0  # (B, T)
    order = torch.arange(1, t + 1, device=hist_boxes.device)  # (T,) 1 = oldest
    last = (seen_t * order).argmax(-1)  # (B,) index of the latest seen frame (0 when none)
    box = hist_boxes.gather(1, last.view(-1, 1, 1).expand(-1, 1, 4)).squeeze(1)  # (B, 4); zeros when none is seen
    seen = seen_t.any(-1)
    age = torch.where(seen, (t - last).float(), torch.zeros_like(last, dtype=torch.float))
    return box, seen, age


def track_cue_features(cat_boxes: torch.Tensor, cat_valid: torch.Tensor, hist_boxes: torch.Tensor) -> torch.Tensor:
    """cat_boxes (B, K, 4), cat_valid (B, K), hist_boxes (B, T, 4) -> (B, K, NUM_FEATURES), zeros for padding rows
    and for every row when no history box is seen."""
    box, seen, age = latest_seen(hist_boxes)  # (B, 4), (B,), (B,)
    last = box.unsqueeze(1)  # (B, 1, 4)
    iou = box_iou(cat_boxes, last)  # (B, K)
    centre = (cat_boxes[..., :2] + cat_boxes[..., 2:]) / 2  # (B, K, 2)
    d = centre - (last[..., :2] + last[..., 2:]) / 2  # (B, K, 2) offset from the last box's centre
    height = lambda x: (x[..., 3] - x[..., 1]).clamp(min=1e-3)  # noqa: E731
    ratio = torch.log(height(cat_boxes) / height(last))  # (B, K)
    on = (seen.unsqueeze(1) & (cat_valid > 0)).float()  # (B, K)
    rows = torch.stack(
        [torch.ones_like(iou), iou, d[..., 0], d[..., 1], ratio, age.unsqueeze(1).expand_as(iou) / hist_boxes.shape[1]],
        -1,
    )  # (B, K, F)
    return rows * on.unsqueeze(-1)


class TrackCue(nn.Module):
    """(B, K, 4), (B, K), (B, T, 4) -> (B, K, D): the MLP of ``track_cue_features``, zero at initialisation."""

    def __init__(self, d: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(NUM_FEATURES, d), nn.GELU(), nn.Linear(d, d))
        nn.init.zeros_(self.mlp[2].weight)
        nn.init.zeros_(self.mlp[2].bias)

    def forward(self, cat_boxes: torch.Tensor, cat_valid: torch.Tensor, hist_boxes: torch.Tensor) -> torch.Tensor:
        return self.mlp(track_cue_features(cat_boxes, cat_valid, hist_boxes))
