"""The top-down map for ``render()``: occupancy grid, the robot with its view cone, the target and distractors."""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_refertrack.sim.state import SimState

FREE_RGB = (235, 235, 230)
OCC_RGB = (70, 70, 80)
ROBOT_RGB = (30, 110, 230)
TARGET_RGB = (220, 40, 40)
DISTRACTOR_RGB = (240, 170, 40)


def draw_topdown(state: SimState, size: int) -> np.ndarray:
    """A (size, size, 3) uint8 map, north up (world +y up), the whole floor plan fitted in."""
    grid = state.grid
    occ = grid.occupied[::-1]  # row 0 = largest y at the top
    img = np.where(occ[..., None], np.array(OCC_RGB, np.uint8), np.array(FREE_RGB, np.uint8)).astype(np.uint8)
    rows, cols = occ.shape
    scale = size / max(rows, cols)
    img = cv2.resize(img, (max(1, int(cols * scale)), max(1, int(rows * scale))), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((size, size, 3), 255, np.uint8)
    canvas[: img.shape[0], : img.shape[1]] = img
    px_per_m = scale / grid.resolution

    def to_px(xy: np.ndarray) -> tuple[int, int]:
        x = (xy[0] - grid.origin[0]) * px_per_m
        y = (rows * grid.resolution - (xy[1] - grid.origin[1])) * px_per_m
        return int(round(x)), int(round(y))

    for h in state.humans:
        if len(h.remaining_route) > 1 and h.is_target:
            pts = np.array([to_px(p) for p in h.remaining_route], np.int32)
            cv2.polylines(canvas, [pts], False, (240, 150, 150), max(1, size // 192))
    r_h = max(2, int(round(0.25 * px_per_m)))
    for h in state.humans:
        colour = TARGET_RGB if h.is_target else DISTRACTOR_RGB
        c = to_px(h.position)
        cv2.circle(canvas, c, r_h, colour, -1)
        tip = to_px(h.position + 0.45 * np.array([np.cos(h.yaw), np.sin(h.yaw)]))
        cv2.line(canvas, c, tip, (0, 0, 0), 1)
    rc = to_px(state.robot.position)
    yaw = state.robot.yaw
    for half in (-np.pi / 4, np.pi / 4):  # the hfov-90 view cone
        end = state.robot.position + 3.0 * np.array([np.cos(yaw + half), np.sin(yaw + half)])
        cv2.line(canvas, rc, to_px(end), (120, 160, 230), 1)
    cv2.circle(canvas, rc, max(2, int(round(state.robot_radius * px_per_m))), ROBOT_RGB, -1)
    tip = to_px(state.robot.position + 0.5 * np.array([np.cos(yaw), np.sin(yaw)]))
    cv2.line(canvas, rc, tip, (255, 255, 255), max(1, size // 192))
    return canvas
