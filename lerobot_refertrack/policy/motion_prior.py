"""The motion prior (ours, ``refer_motion_weight``; evaluation and deployment only): a catalog row where the referred
person's box is predicted to be gains refer logits, so a referral follows the referred box's motion through a crossing.

On AT the distractors look like the target, so neither the description nor the appearance template
(``policy/appearance_gate.py``) tells them apart, and the tracker's ids (``refer_track_bonus``) swap when two boxes
overlap. Handed the right row every step the tiny policy gains 35 SR points there (README "AD"). What is left to tell
the target from a look-alike crossing it is where each is going: the prior keeps, per env, a constant-velocity model
of the box the policy referred to (the state of a tracker's Kalman filter, without its covariance):

    v <- smoothing * (box - last) / gap + (1 - smoothing) * v    on each referral, gap = steps since the last one
    prediction = last + v * gap                                   gap steps after the last referral

and scores each valid row by a Gaussian of its distance to the prediction, in units of the predicted box's height
(so near and far people are judged alike):

    d^2 = ((cx - cx_p)^2 + (cy - cy_p)^2 + (h - h_p)^2) / h_p^2,    score = exp(-d^2 / (2 sigma^2))

The score's width grows by ``sigma_growth`` per step without a referral (the prediction blurs as it ages, as a Kalman
filter's covariance grows). The policy adds ``weight * (score - centre)`` to each valid row's refer logit while a
prediction is live (``<NO_EXIST>`` unchanged), so with ``centre`` > 0 a row far from the prediction loses logits to
``<NO_EXIST>``: a look-alike walking away from where the target went is declined while the target is hidden. Boxes are
the catalog's normalized xyxy. After ``max_gap`` steps without a referral the prediction is dropped (no bonus) and the
next referral starts a new model at rest. It holds a wrong referral as firmly as a right one: it is
continuity, not identity.

Measured (README "AE", 100 AT training episodes): the identity switches fall from 55 to 34 episodes and SR does not
move, as the robot still loses the target out of view; off by default.
"""

from __future__ import annotations

import math

import torch


class MotionPrior:
    """Per-env constant-velocity models of the referred box for B running episodes (a new prior for new episodes)."""

    def __init__(
        self, sigma: float, smoothing: float, max_gap: int, batch_size: int, sigma_growth: float = 0.0
    ) -> None:
        if not (sigma > 0 and math.isfinite(sigma)):  # NaN too
            raise ValueError(f"the motion prior's sigma must be a finite box-height fraction > 0, got {sigma}")
        if not (sigma_growth >= 0 and math.isfinite(sigma_growth)):  # NaN too
            raise ValueError(f"the motion prior's sigma_growth must be finite and >= 0, got {sigma_growth}")
        if not 0 < smoothing <= 1:
            raise ValueError(f"the motion prior's smoothing must be in (0, 1], got {smoothing}")
        if max_gap < 1:
            raise ValueError(f"the motion prior's max_gap must be >= 1 step, got {max_gap}")
        self.sigma, self.smoothing, self.max_gap, self.batch_size = sigma, smoothing, max_gap, batch_size
        self.sigma_growth = sigma_growth
        self.last = torch.zeros(batch_size, 4)  # (B, 4) the last referred box, normalized xyxy
        self.velocity = torch.zeros(batch_size, 4)  # (B, 4) per step
        self.gap = torch.full((batch_size,), max_gap + 1, dtype=torch.long)  # (B,) steps since the last referral

    def _check(self, b: int, what: str) -> None:
        if b != self.batch_size:
            raise ValueError(f"the motion prior holds {self.batch_size} envs, got {what} for {b}")

    def row_scores(self, boxes: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """boxes (B, K, 4) normalized xyxy, valid (B, K) -> (B, K) scores in [0, 1] for this step (before ``update``),
        NaN for padding and for envs without a live prediction."""
        self._check(boxes.shape[0], f"boxes {tuple(boxes.shape)}")
        gap = (self.gap + 1).to(boxes.device)  # (B,) this step is one more after the last referral
        pred = self.last.to(boxes.device) + self.velocity.to(boxes.device) * gap[:, None]  # (B, 4)
        live = gap <= self.max_gap  # (B,)
        c = _centre_height(boxes.float())  # (B, K, 3)
        cp = _centre_height(pred)[:, None]  # (B, 1, 3)
        d2 = ((c - cp) ** 2).sum(-1) / cp[..., 2].clamp(min=1e-3) ** 2  # (B, K)
        sigma = self.sigma + self.sigma_growth * (gap - 1).float()  # (B,) the prediction blurs as it ages
        score = torch.exp(-0.5 * d2 / sigma[:, None] ** 2)
        return torch.where((valid > 0) & live[:, None], score, torch.full_like(score, float("nan")))

    def update(self, referred: torch.Tensor, box: torch.Tensor) -> None:
        """referred (B,) bool, box (B, 4) the referred rows' boxes (anything where not referred): a referral updates
        its env's model; no referral ages it by one step."""
        self._check(box.shape[0], f"boxes {tuple(box.shape)}")
        referred, box = referred.detach().cpu(), box.detach().float().cpu()
        gap = self.gap + 1  # (B,) steps from the last referral to this one
        fresh = referred & (gap <= self.max_gap)  # (B,) continues a live model; a new one starts at rest
        a = self.smoothing
        step_v = (box - self.last) / gap[:, None].float()  # (B, 4)
        restart = torch.where(referred[:, None], torch.zeros_like(self.velocity), self.velocity)
        self.velocity = torch.where(fresh[:, None], a * step_v + (1 - a) * self.velocity, restart)
        self.last = torch.where(referred[:, None], box, self.last)
        self.gap = torch.where(referred, torch.zeros_like(gap), gap)


def _centre_height(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyxy -> (..., 3) centre x, centre y, height."""
    x0, y0, x1, y1 = boxes.unbind(-1)
    return torch.stack([0.5 * (x0 + x1), 0.5 * (y0 + y1), y1 - y0], dim=-1)
