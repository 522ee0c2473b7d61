"""Wrong-track histories: a training augmentation that shows the policy its own identity switch (ours).

In closed loop the TVBI history holds the boxes the policy referred to, so once it has switched to a distractor, every
history box and the track cue (``track_cue``) point at that distractor. Training histories come from the labels and
follow the target (``wrong_target_rate`` only swaps single frames), so the model never sees a consistent wrong track
and learns to keep whatever track it is on. Here a share of the eligible rows gets its whole history replaced by the
boxes of one distractor, followed by its tracker id (``observation.catalog.track_id``) across the window; the label
stays on the target, so the model learns to let the description overrule the track. The caller makes only rows whose
instruction describes the target eligible: where it names the target only as the first person seen, the track is the
only evidence, and a distractor's history would be a wrong lesson.
"""

from __future__ import annotations

import torch


def distractor_track(
    cat: torch.Tensor, valid: torch.Tensor, track_id: torch.Tensor, slot: torch.Tensor, rows: torch.Tensor, prob: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """One distractor's boxes over the history frames of a window, for a random ``prob`` share of ``rows``.

    cat (B, T, K, 4) and valid (B, T, K), the catalog of every frame (the last one is the current frame); track_id
    (B, T, K) the rows' tracker ids (-1 = none); slot (B,) the current frame's label (K = <NO_EXIST>); rows (B,) bool.
    The distractor is a random valid row of the current frame other than the label, with an id, seen in at least one
    history frame. Returns its boxes (B, T-1, 4) (zeros where it is not in the catalog; all zeros for rows not
    swapped) and swapped (B,) bool.
    """
    b, _, k = valid.shape
    dev = cat.device
    cur_id = track_id[:, -1].long()  # (B, K)
    not_label = torch.arange(k, device=dev)[None] != slot[:, None]  # (B, K)
    # (B, K, T-1, K): current row k's id held by valid row j of history frame t
    in_hist = (track_id[:, None, :-1].long() == cur_id[:, :, None, None]) & (valid[:, None, :-1] > 0)
    seen = in_hist.any(-1).any(-1)  # (B, K) the current row was in some history frame
    candidate = (valid[:, -1] > 0) & (cur_id >= 0) & not_label & seen  # (B, K)
    pick = torch.rand(b, k, device=dev).masked_fill(~candidate, -1.0).argmax(-1)  # (B,)
    swapped = rows & candidate.any(-1) & (torch.rand(b, device=dev) < prob)  # (B,)
    match = in_hist[torch.arange(b, device=dev), pick]  # (B, T-1, K)
    row = match.float().argmax(-1)  # (B, T-1) the first matching row of each history frame
    boxes = cat[:, :-1].gather(2, row[..., None, None].expand(-1, -1, 1, 4)).squeeze(2)  # (B, T-1, 4)
    present = match.any(-1) & swapped[:, None]  # (B, T-1)
    return boxes * present.unsqueeze(-1), swapped
