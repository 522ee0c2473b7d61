"""The token sequence: a fixed layout, built from embeddings, with a 2-D mask and positions from the mask.

    [instr (Li, left-padded)] <cat> (<ped_k> P_bbox(box_k)) x K <NO_EXIST> </cat>
    <vis> (TVBI_t + 4 coarse) x (H-1)  (TVI + 64 fine) </vis>  <reasoning_refer>      <- pass 1 (prefix)
    <ped_k> | <NO_EXIST>  </reasoning_refer>  <act>                                   <- pass 2 (3 tokens)

Without Refer-CoT the prefix ends in ``<act>`` and there is no pass 2. Invalid catalog rows keep their place (the
length is fixed) but are masked out of attention. Positions (``RefertrackConfig.position_ids``):
- ``"from_mask"`` (ours, tiny): ``cumsum(mask) - 1``, so padding never shifts positions, and results do not depend on
  how much padding there is.
- ``"sequential"`` (the reference, paper): 0..L-1 over the sequence, masked catalog slots included; only the
  instruction's left padding is skipped (the reference runs one unpadded instruction, so a row here gets its positions).

The reference (paper preset, ``no_exist_box``) also puts ``P_bbox(0)`` after ``<NO_EXIST>``: ``... <NO_EXIST> P_bbox(0)
</cat>``, and its act token is a learned parameter rather than the embedding of ``<act>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class SequenceLayout:
    """Start offsets of each part of the prefix, for given (Li, K, H, fine/coarse counts)."""

    instr_len: int
    num_slots: int
    history: int  # H - 1 history frames
    coarse: int  # tokens per history frame
    fine: int  # tokens of the current frame
    refer_cot: bool
    no_exist_box: bool = False  # <NO_EXIST> is followed by a P_bbox(0) token (the reference)

    @property
    def cat_open(self) -> int:
        return self.instr_len

    def slot_id(self, k: int) -> int:
        """Position of <ped_k> (its box token follows)."""
        return self.cat_open + 1 + 2 * k

    @property
    def slot_box_positions(self) -> list[int]:
        return [self.slot_id(k) + 1 for k in range(self.num_slots)]

    @property
    def no_exist(self) -> int:
        return self.cat_open + 1 + 2 * self.num_slots

    @property
    def vis_open(self) -> int:
        return self.no_exist + (3 if self.no_exist_box else 2)

    @property
    def current_indicator(self) -> int:
        return self.vis_open + 1 + self.history * (1 + self.coarse)

    @property
    def length(self) -> int:
        """Prefix length: ... </vis> then <reasoning_refer> (Refer-CoT) or <act>."""
        return self.current_indicator + 1 + self.fine + 2


def build_prefix(
    layout: SequenceLayout,
    instr: torch.Tensor,  # (B, Li, D) instruction embeddings
    instr_mask: torch.Tensor,  # (B, Li) 0/1
    tok: dict[str, torch.Tensor],  # structure-token embeddings, each (D,)
    slot_id_emb: torch.Tensor,  # (K, D) <ped_k> embeddings
    slot_box_emb: torch.Tensor,  # (B, K, D) P_bbox(box) (+ RoI appearance)
    slot_valid: torch.Tensor,  # (B, K) 0/1
    no_exist_emb: torch.Tensor,  # (D,)
    hist_indicator: torch.Tensor,  # (B, H-1, D) TVBI (or TVI)
    hist_coarse: torch.Tensor,  # (B, H-1, c, D)
    cur_indicator: torch.Tensor,  # (D,) TVI of the current frame
    cur_fine: torch.Tensor,  # (B, f, D)
    last_token: torch.Tensor,  # (D,) <reasoning_refer> or <act>
    no_exist_box_emb: torch.Tensor | None = None,  # (D,) P_bbox(0) after <NO_EXIST> (layout.no_exist_box)
) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns embeds (B, L, D) and mask (B, L) int64, L = layout.length."""
    b, _, d = instr.shape
    k = slot_id_emb.shape[0]

    def one(e: torch.Tensor) -> torch.Tensor:  # (D,) -> (B, 1, D)
        return e.view(1, 1, d).expand(b, 1, d)

    slots = torch.stack([slot_id_emb.unsqueeze(0).expand(b, k, d), slot_box_emb], dim=2).reshape(b, 2 * k, d)
    hist = torch.cat([hist_indicator.unsqueeze(2), hist_coarse], dim=2).reshape(b, -1, d)  # (B, (H-1)(1+c), D)
    if layout.no_exist_box != (no_exist_box_emb is not None):
        raise ValueError(f"layout.no_exist_box={layout.no_exist_box} but no_exist_box_emb is {no_exist_box_emb}")
    no_exist = [one(no_exist_emb)] + ([one(no_exist_box_emb)] if no_exist_box_emb is not None else [])
    parts = [
        instr,
        one(tok["cat_open"]),
        slots,
        *no_exist,
        one(tok["cat_close"]),
        one(tok["vis_open"]),
        hist,
        one(cur_indicator),
        cur_fine,
        one(tok["vis_close"]),
        one(last_token),
    ]
    embeds = torch.cat(parts, dim=1)
    ones = torch.ones(b, 1, dtype=torch.long, device=instr.device)
    slot_mask = slot_valid.long().repeat_interleave(2, dim=1)  # (B, 2K)
    n_rest = layout.length - layout.no_exist
    mask = torch.cat([instr_mask.long(), ones, slot_mask, ones.expand(b, n_rest)], dim=1)
    if embeds.shape[1] != layout.length or mask.shape[1] != layout.length:
        raise RuntimeError(f"sequence length {embeds.shape[1]} != layout length {layout.length}")
    return embeds, mask


def positions_from_mask(mask: torch.Tensor) -> torch.Tensor:
    """(B, L) 0/1 -> (B, L) position ids: cumsum(mask) - 1, clamped at 0 for leading padding."""
    return (mask.cumsum(dim=1) - 1).clamp(min=0)


def sequence_positions(mask: torch.Tensor, instr_len: int, mode: str) -> torch.Tensor:
    """(B, L) mask -> (B, L) RoPE position ids. "from_mask": cumsum(mask) - 1 (ours). "sequential": every token after
    the instruction counts, masked catalog slots included (the reference); the instruction's left padding does not."""
    if mode == "from_mask":
        return positions_from_mask(mask)
    if mode != "sequential":
        raise ValueError(f"position_ids must be 'sequential' or 'from_mask', got {mode!r}")
    counted = mask.clone()
    counted[:, instr_len:] = 1
    return positions_from_mask(counted)
