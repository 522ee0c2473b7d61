"""Refer crops: a training augmentation that moves the target off the centre of navigation windows (ours).

The expert keeps the target in the middle of the frame, so on navigation rows "the most central box" is nearly always
the right answer and a model can refer by position alone. A refer crop zooms every frame of a navigation window into
one square window (side ``s`` of the frame, inside it) aimed at a random person of the current catalog, resizes it
back to the frame's size, and maps the catalog and the target's history boxes into it: the same scene seen by a
narrower camera turned towards someone, where the target keeps its label but need not be central. A box that keeps
less than ``min_visible`` of its width or height in the window becomes padding. The waypoints were the expert's for
the uncropped camera, so a cropped row trains the referral only: the caller masks its waypoint loss.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def crop_boxes(boxes: torch.Tensor, x0: torch.Tensor, y0: torch.Tensor, s: torch.Tensor, min_visible: float):
    """boxes (B, ..., 4) normalized xyxy, all-zero = not seen; x0, y0, s (B,) the window's corner and side.

    Returns the boxes in window coordinates, clipped to [0, 1], and (B, ...) kept: seen and at least ``min_visible``
    of the box's width and height inside the window. Boxes that are not kept are zeros.
    """
    shape = (-1,) + (1,) * (boxes.dim() - 1)
    x0, y0, s = x0.view(shape), y0.view(shape), s.view(shape)
    origin = torch.cat([x0, y0, x0, y0], dim=-1)  # (B, 1.., 4)
    moved = (boxes - origin) / s  # (B, ..., 4) window coordinates, unclipped
    clipped = moved.clamp(0.0, 1.0)
    size = (moved[..., 2:] - moved[..., :2]).clamp(min=1e-6)  # (B, ..., 2) unclipped width, height
    inside = (clipped[..., 2:] - clipped[..., :2]) / size  # (B, ..., 2) fraction of each side in the window
    kept = (boxes.abs().sum(-1) > 0) & (inside >= min_visible).all(-1)  # (B, ...)
    return clipped * kept.unsqueeze(-1), kept


def refer_crop(
    images: torch.Tensor,
    cat: torch.Tensor,
    valid: torch.Tensor,
    target_box: torch.Tensor | None,
    slot: torch.Tensor,
    rows: torch.Tensor,
    prob: float,
    scale: tuple[float, float],
    min_visible: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Crops a random ``prob`` share of the eligible ``rows`` (B,) bool of a training window.

    images (B, T, 3, h, w); cat (B, T, K, 4) and valid (B, T, K), the catalog of every frame; target_box (B, T, 4)
    the target's box per frame (zeros = not seen) or None; slot (B,) the current frame's label (K = <NO_EXIST>).
    A row whose target would leave the current catalog is not cropped, so every label stays true.
    Returns (images, cat, valid, target_box, cropped (B,) bool), new tensors; uncropped rows are unchanged.
    """
    b, t, _, h, w = images.shape
    k = cat.shape[2]
    dev = images.device
    lo, hi = scale
    s = lo + (hi - lo) * torch.rand(b, device=dev)  # (B,) window side, a fraction of the frame
    # aim at a random person of the current frame (the target included, so the centre is no anti-cue), else anywhere
    cur_valid = valid[:, -1] > 0  # (B, K)
    pick = torch.rand(b, k, device=dev).masked_fill(~cur_valid, -1.0).argmax(-1)  # (B,)
    aim = cat[torch.arange(b, device=dev), -1, pick]  # (B, 4)
    centre = torch.where(cur_valid.any(-1, keepdim=True), (aim[:, :2] + aim[:, 2:]) / 2, torch.rand(b, 2, device=dev))
    centre = centre.clamp((s / 2)[:, None], (1 - s / 2)[:, None])  # (B, 2) the window stays inside the frame
    x0, y0 = centre[:, 0] - s / 2, centre[:, 1] - s / 2  # (B,)

    new_cat, kept = crop_boxes(cat, x0, y0, s, min_visible)  # (B, T, K, 4), (B, T, K)
    new_valid = valid * kept.float()
    has_target = slot < k
    target_kept = kept[:, -1].gather(1, slot.clamp(max=k - 1)[:, None])[:, 0]  # (B,)
    cropped = rows & (torch.rand(b, device=dev) < prob) & (~has_target | target_kept)  # (B,)
    if not cropped.any():
        return images, cat, valid, target_box, cropped

    # every frame of a cropped row through one affine grid: output (u, v) in [-1, 1] reads input s * (u, v) + c
    theta = torch.zeros(b, 2, 3, device=dev, dtype=images.dtype)
    theta[:, 0, 0] = theta[:, 1, 1] = s
    theta[:, 0, 2], theta[:, 1, 2] = 2 * centre[:, 0] - 1, 2 * centre[:, 1] - 1
    sel = cropped.nonzero()[:, 0]  # (Bc,)
    frames = images[sel].flatten(0, 1)  # (Bc*T, 3, h, w)
    grid = F.affine_grid(theta[sel].repeat_interleave(t, 0), list(frames.shape), align_corners=False)
    images = images.clone()
    images[sel] = F.grid_sample(frames, grid, mode="bilinear", align_corners=False).view(-1, t, 3, h, w)

    row = cropped.view(b, 1, 1)
    cat = torch.where(row.unsqueeze(-1), new_cat, cat)
    valid = torch.where(row, new_valid, valid)
    if target_box is not None:
        new_box, _ = crop_boxes(target_box, x0, y0, s, min_visible)  # (B, T, 4)
        target_box = torch.where(row, new_box, target_box)
    return images, cat, valid, target_box, cropped
