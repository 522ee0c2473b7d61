"""Per-episode streaming state of ``select_action``: the history window of projected coarse tokens and the FIFO of
referred-target boxes (capacity H-1), filled by the model's own choices.

At the first step the window holds the first frame's tokens repeated with zero boxes ("not seen"), which is exactly
what training sees at an episode start (LeRobot repeats the first frame and marks it ``_is_pad``; padded frames get
the zero box). With ``keep_frames`` the raw frames are kept too, for the naive "recompute history" baseline.

``history_box_padding="earliest"`` (the reference, paper preset): the padded history entries before the episode start
take the earliest real box seen in the window instead of zeros (``pad_with_earliest_box``, shared with training).
"""

from __future__ import annotations

import torch


def pad_with_earliest_box(boxes: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    """boxes (B, T, 4), pad (B, T) bool -> (B, T, 4): padded rows take the earliest non-zero box of a real row.

    A row with no real non-zero box keeps its zeros ("not seen").
    """
    seen = (~pad.bool()) & (boxes.abs().sum(-1) > 0)  # (B, T) real rows with a box
    first = torch.where(seen.any(1), seen.float().argmax(1), torch.zeros_like(seen[:, 0], dtype=torch.long))  # (B,)
    earliest = boxes[torch.arange(boxes.shape[0], device=boxes.device), first]  # (B, 4)
    earliest = earliest * seen.any(1, keepdim=True)
    return torch.where(pad.bool().unsqueeze(-1), earliest.unsqueeze(1).expand_as(boxes), boxes)


class StreamMemory:
    def __init__(self, history: int, keep_frames: bool = False):
        self.history = history  # H - 1
        self.keep_frames = keep_frames
        self.reset()

    def reset(self) -> None:
        self.coarse: torch.Tensor | None = None  # (B, H-1, c, D) projected coarse tokens of the history frames
        self.boxes: torch.Tensor | None = None  # (B, H-1, 4) referred boxes, zeros = not seen
        self.frames: torch.Tensor | None = None  # (B, H-1, 3, h, w) raw frames (keep_frames only)
        self.steps = 0

    @property
    def empty(self) -> bool:
        return self.coarse is None

    def start(self, coarse_now: torch.Tensor, frame_now: torch.Tensor) -> None:
        """First step of an episode: the window is the first frame repeated, boxes zero."""
        b = coarse_now.shape[0]
        self.coarse = coarse_now.unsqueeze(1).repeat(1, self.history, 1, 1)
        self.boxes = coarse_now.new_zeros(b, self.history, 4)
        if self.keep_frames:
            self.frames = frame_now.unsqueeze(1).repeat(1, self.history, 1, 1, 1)

    def history_boxes(self, padding: str) -> torch.Tensor:
        """(B, H-1, 4) boxes for the prefix: padding "zero" as stored, "earliest" via ``pad_with_earliest_box``."""
        if padding == "zero" or self.history == 0:
            return self.boxes
        n_pad = max(self.history - self.steps, 0)  # entries from before the episode start
        pad = (torch.arange(self.history, device=self.boxes.device) < n_pad).expand(self.boxes.shape[0], -1)
        return pad_with_earliest_box(self.boxes, pad)

    def check_batch(self, b: int) -> None:
        if self.coarse is not None and self.coarse.shape[0] != b:
            raise ValueError(
                f"batch size changed mid-episode from {self.coarse.shape[0]} to {b}: call policy.reset() first"
            )

    def push(self, coarse_now: torch.Tensor, box_now: torch.Tensor, frame_now: torch.Tensor) -> None:
        """Shift the window by one: drop the oldest frame, append this one with the box the model chose."""
        if self.history == 0:
            self.steps += 1
            return
        self.coarse = torch.cat([self.coarse[:, 1:], coarse_now.unsqueeze(1)], dim=1)
        self.boxes = torch.cat([self.boxes[:, 1:], box_now.unsqueeze(1).to(self.boxes.dtype)], dim=1)
        if self.keep_frames:
            self.frames = torch.cat([self.frames[:, 1:], frame_now.unsqueeze(1)], dim=1)
        self.steps += 1
