"""The appearance gate (ours, ``refer_gate_min_cos``; evaluation and deployment only): a referral must look like the
person the policy referred to at the episode's start, or it becomes ``<NO_EXIST>``.

On DT the tiny policy's identity switches happen mostly while the target is out of the catalog (occluded, out of view
or missed by the detector): it then refers to a distractor, as confidently as it refers right (median softmax 0.99
either way), so no confidence threshold separates the two. The catalog rows' RoI tokens do: they are the policy's own
appearance features of each box (``vision.roi_tokens``, trained through the refer and attribute losses). The gate keeps,
per env, the mean direction of the RoI tokens of the first ``template_steps`` rows the policy referred to in the
episode (the description is easiest to ground at the start, with the target in view), and declines a later referral
whose RoI token has a cosine similarity below ``min_cos`` with it. The template then stays fixed: one updated with the
accepted referrals drifts towards the distractors it lets through (measured, README "V").

It is a re-identification check in the sense of appearance-based trackers (e.g. DeepSORT's appearance descriptor gate),
with the policy's features instead of a separate re-ID network. It cannot tell apart people who look the same (AT's
distractors), and it declines the target when its appearance changes beyond ``min_cos`` (pose, distance, partial
occlusion). With ``keep`` (``refer_gate_keep_track``) a referral to the tracker id the policy referred to last passes
whatever its cosine: only a change of track is checked, as a tracker re-identifies only the tracks it lost.

The same template serves the re-identification bonus (``refer_reid_weight``, ``row_cosines``): every catalog row's
refer logit gains in proportion to its cosine with the template, so a target back in the catalog can win the referral
back from the distractor followed meanwhile, where the gate can only decline. With ``min_cos`` 0 the gate keeps the
template and declines nothing.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


class AppearanceGate:
    """Per-env appearance templates of B running episodes (a new gate for new episodes)."""

    def __init__(self, min_cos: float, template_steps: int, batch_size: int) -> None:
        if not 0 <= min_cos < 1:  # NaN too
            raise ValueError(f"the appearance gate's min_cos must be in [0, 1) (0: declines nothing), got {min_cos}")
        if template_steps < 1:
            raise ValueError(f"the appearance gate's template_steps must be >= 1, got {template_steps}")
        self.min_cos, self.template_steps, self.batch_size = min_cos, template_steps, batch_size
        self.template: torch.Tensor | None = None  # (B, D) sum of the first referrals' unit RoI tokens
        self.count = torch.zeros(batch_size, dtype=torch.long)  # (B,) referrals in the template so far

    def __call__(
        self, slot: torch.Tensor, roi: torch.Tensor, keep: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """slot (B,) referred rows, K = <NO_EXIST>; roi (B, K, D) the rows' RoI tokens; keep (B,) bool, referrals
        passed whatever their cosine (the continuing track) -> (B,) slots with the declined referrals set to K, and
        (B,) the cosine of each referral to its template (NaN: none, or no template yet)."""
        b, k, d = roi.shape
        if slot.shape != (b,) or b != self.batch_size:
            raise ValueError(
                f"the appearance gate holds {self.batch_size} envs, got slots {tuple(slot.shape)}, "
                f"RoI tokens {tuple(roi.shape)}"
            )
        if self.template is None:
            self.template = roi.new_zeros(b, d)
        count = self.count.to(slot.device)
        referred = slot < k  # (B,)
        v = F.normalize(roi[torch.arange(b, device=slot.device), slot.clamp(max=k - 1)].float(), dim=-1)  # (B, D)
        ready = count >= self.template_steps  # (B,) the template is complete
        cos = (v * F.normalize(self.template, dim=-1)).sum(-1)  # (B,)
        cos = torch.where(referred & ready, cos, torch.full_like(cos, float("nan")))
        building = referred & ~ready
        self.template = self.template + v * building.unsqueeze(-1).to(v.dtype)
        self.count = (count + building.long()).cpu()
        declined = referred & ready & (cos < self.min_cos) & (self.min_cos > 0)
        if keep is not None:
            declined = declined & ~keep.to(slot.device)
        return torch.where(declined, torch.full_like(slot, k), slot), cos

    def row_cosines(self, roi: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """roi (B, K, D) the rows' RoI tokens, valid (B, K) -> (B, K) each valid row's cosine to its env's template;
        NaN for padding rows and for envs whose template is not complete yet."""
        b, k, d = roi.shape
        if b != self.batch_size or valid.shape != (b, k):
            raise ValueError(
                f"the appearance gate holds {self.batch_size} envs, got RoI tokens {tuple(roi.shape)}, "
                f"valid {tuple(valid.shape)}"
            )
        if self.template is None:
            return roi.new_full((b, k), float("nan"))
        cos = (F.normalize(roi.float(), dim=-1) * F.normalize(self.template, dim=-1)[:, None]).sum(-1)  # (B, K)
        ready = (self.count.to(roi.device) >= self.template_steps)[:, None]  # (B, 1)
        return torch.where(ready & (valid > 0), cos, torch.full_like(cos, float("nan")))
