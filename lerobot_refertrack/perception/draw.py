"""Frames with boxes drawn: the catalog's slots, the referred one highlighted, and the instruction.

Pure numpy + OpenCV. Used by the demo and the README pictures; nothing on the hot path.
"""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_refertrack.perception.floor import strip_edges

SLOT_COLOUR = (200, 200, 200)  # RGB of an unchosen catalog slot
CHOSEN_COLOUR = (40, 230, 40)  # RGB of the referred slot
NO_EXIST_COLOUR = (230, 60, 40)  # RGB of the caption when the answer is <NO_EXIST>
CAPTION_CHAR_PX = 8  # width of one caption character at font scale 0.4: the caption is cut to fit the frame
FREE_SPACE_COLOUR = (255, 150, 30)  # RGB of the predicted-obstacle bars
FREE_SPACE_STRIP = 0.2  # the bars' strip: this fraction of the frame's height, at its bottom


def draw_catalog(
    frame: np.ndarray,
    boxes: np.ndarray,
    valid: np.ndarray,
    chosen: int | None = None,
    caption: str = "",
    scale: int = 3,
) -> np.ndarray:
    """Returns an upscaled copy of ``frame`` (H, W, 3) uint8 with each valid slot's box and index drawn.

    boxes: (K, 4) normalized xyxy; valid: (K,) 0/1; chosen: the referred slot, K for <NO_EXIST>, None for none.
    """
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
    k = len(boxes)
    h, w = frame.shape[:2]
    img = np.ascontiguousarray(cv2.resize(frame, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST))
    for i in np.flatnonzero(np.asarray(valid) > 0):
        x1, y1, x2, y2 = (np.asarray(boxes[i]) * [w * scale, h * scale, w * scale, h * scale]).astype(int)
        colour = CHOSEN_COLOUR if chosen == i else SLOT_COLOUR
        cv2.rectangle(img, (x1, y1), (x2, y2), colour, 3 if chosen == i else 1)
        cv2.putText(img, str(i), (x1 + 2, max(y1 - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    if chosen is not None:
        answer = "<NO_EXIST>" if chosen >= k else f"<ped_{chosen}>"
        colour = NO_EXIST_COLOUR if chosen >= k else CHOSEN_COLOUR
        cv2.putText(img, answer, (4, h * scale - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    if caption:
        fits = max(1, (w * scale - 8) // CAPTION_CHAR_PX)
        cv2.putText(img, caption[:fits], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def draw_free_space(img: np.ndarray, free_m: np.ndarray, range_m: float) -> np.ndarray:
    """Draws on ``img`` (H, W, 3) uint8, in place, a strip of ``F`` bars along its bottom, one per image column of
    ``free_m`` (F,) metres: the nearer the predicted obstacle, the taller the bar (none at ``range_m`` and beyond)."""
    free = np.asarray(free_m, dtype=np.float64)
    if free.ndim != 1 or not np.isfinite(free).all() or range_m <= 0:
        raise ValueError(f"free_m must be (F,) finite metres and range_m > 0, got {free.shape}, {range_m}")
    h, w = img.shape[:2]
    strip = int(FREE_SPACE_STRIP * h)
    near = 1.0 - np.clip(free / range_m, 0.0, 1.0)  # (F,) 0 = free, 1 = blocked at the robot
    edges = strip_edges(w, len(free))
    for c, n in enumerate(near):
        top = h - int(round(n * strip))
        if top < h:
            cv2.rectangle(img, (edges[c] + 1, top), (edges[c + 1] - 2, h - 1), FREE_SPACE_COLOUR, -1)
    return img
