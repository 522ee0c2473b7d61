"""The simulator-state API: what the expert (oracle) and the data tools may read. No pixels, numpy only.

All values are in SI units in the world frame (x, y on the floor, z up, yaw counter-clockwise from +x) unless a field
says "body frame" (x forward, y left). Every object is a frozen snapshot: reading it never changes the episode.

Example (the expert's loop)::

    import gymnasium as gym
    import numpy as np
    import lerobot_refertrack.sim  # registers the gym ids

    env = gym.make("gym_evt_track/DT", image_size=128)
    obs, info = env.reset(seed=3)
    done = False
    while not done:
        s = env.unwrapped.sim_state()          # SimState
        tgt = s.target                          # HumanState with is_target=True
        d = np.hypot(*(tgt.position - s.robot.position))
        cell = s.grid.world_to_cell(tgt.position)   # (row, col) on the occupancy grid
        free = s.grid.is_free(s.robot.position, s.robot_radius)
        cmd = np.array([0.5, 0.0, 0.0], np.float32)  # body-frame [vx, vy, wz], m/s, m/s, rad/s
        obs, reward, terminated, truncated, info = env.step(cmd)
        done = terminated or truncated
    print(info["sr"], info["tr"], info["cr"], info["is_success"])

``env.unwrapped.sim_state()`` is valid after ``reset`` and after each ``step``. Its ``detections`` are those of the
frame that the last observation carries (ground truth from the segmentation render, occlusion-aware).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OccupancyGrid:
    """A top-down boolean grid of the static world (walls and furniture), ``True`` = occupied.

    Cell ``(row, col)`` covers world ``x in [origin_x + col*res, origin_x + (col+1)*res)`` and
    ``y in [origin_y + row*res, origin_y + (row+1)*res)``. Everything outside the grid counts as occupied.
    """

    occupied: np.ndarray  # (rows, cols) bool
    resolution: float  # metres per cell
    origin: np.ndarray  # (2,) float64, world (x, y) of the corner of cell (0, 0)
    opaque: np.ndarray | None = None  # (rows, cols) bool: the cells that hide a person from the camera (walls and
    # tall furniture; a camera at 0.78 m sees a person's upper body over a table); None: every occupied cell

    @property
    def sight_blocked(self) -> np.ndarray:
        """``(rows, cols)`` bool: the cells that block the camera's view (``opaque``, else ``occupied``)."""
        return self.occupied if self.opaque is None else self.opaque

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.occupied.shape[0]), int(self.occupied.shape[1])

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """World ``(..., 2)`` (x, y) -> integer ``(..., 2)`` (row, col). May be outside the grid."""
        p = np.asarray(xy, dtype=np.float64)
        col = np.floor((p[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((p[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """Integer ``(..., 2)`` (row, col) -> world ``(..., 2)`` (x, y) of the cell centres."""
        c = np.asarray(rc, dtype=np.float64)
        x = self.origin[0] + (c[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (c[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def in_bounds(self, rc: np.ndarray) -> np.ndarray:
        """Whether ``(..., 2)`` (row, col) cells lie on the grid."""
        c = np.asarray(rc)
        rows, cols = self.shape
        return (c[..., 0] >= 0) & (c[..., 0] < rows) & (c[..., 1] >= 0) & (c[..., 1] < cols)

    def is_free(self, xy: np.ndarray, radius: float = 0.0) -> bool:
        """Whether a disc of ``radius`` metres at world (x, y) touches no occupied cell (nor leaves the grid)."""
        p = np.asarray(xy, dtype=np.float64)
        if p.shape != (2,) or not np.isfinite(p).all():
            raise ValueError(f"xy must be a finite (2,) world position, got {p.tolist()}")
        r_cells = int(np.ceil(radius / self.resolution))
        row, col = self.world_to_cell(p)
        rows, cols = self.shape
        r0, r1, c0, c1 = row - r_cells, row + r_cells + 1, col - r_cells, col + r_cells + 1
        if r0 < 0 or c0 < 0 or r1 > rows or c1 > cols:
            return False
        patch = self.occupied[r0:r1, c0:c1]
        if not patch.any():
            return True
        rr, cc = np.nonzero(patch)
        centres = self.cell_to_world(np.stack([rr + r0, cc + c0], axis=-1))
        # A cell blocks when the disc reaches the cell's square (centre distance minus half a cell diagonal-ish).
        dist = np.hypot(centres[:, 0] - p[0], centres[:, 1] - p[1]) - 0.5 * self.resolution
        return bool((dist >= radius).all())


@dataclass(frozen=True)
class RobotState:
    position: np.ndarray  # (2,) world x, y, metres
    yaw: float  # radians, world frame
    velocity: np.ndarray  # (3,) measured body-frame [vx, vy, wz] (m/s, m/s, rad/s), after limits
    command: np.ndarray  # (3,) the last command after clipping, body frame


@dataclass(frozen=True)
class RobotLimits:
    max_velocity: np.ndarray  # (3,) |vx|, |vy|, |wz| upper bounds (m/s, m/s, rad/s); vx may also have min_vx
    min_vx: float  # m/s, the most negative forward speed (backing up)
    max_acceleration: np.ndarray  # (3,) per-axis acceleration bounds (m/s^2, m/s^2, rad/s^2)


@dataclass(frozen=True)
class HumanState:
    id: int  # person id, also its ground-truth track id in the catalog
    position: np.ndarray  # (2,) world x, y
    yaw: float  # radians, walking direction
    velocity: np.ndarray  # (2,) world-frame velocity this step, m/s
    is_target: bool
    status: str  # "walking", "turning" (in place), "paused" (route pause, yielding), "waiting" or "finished"
    remaining_route: np.ndarray  # (N, 2) world waypoints still ahead, the current position first
    attributes: dict  # attribute name -> value, as in schema.ATTRIBUTES
    radius: float  # collision radius, metres
    max_speed: float  # m/s, the fastest it walks: its nominal speed times the top of its per-step speed factor


@dataclass(frozen=True)
class Detections:
    """Ground-truth persons of one frame, from the segmentation render (occlusion-aware): visible persons only."""

    boxes_px: np.ndarray  # (N, 4) float32 pixel xyxy of the visible pixels (x2, y2 exclusive)
    ids: np.ndarray  # (N,) int64 person ids
    visible_px: np.ndarray  # (N,) int64 visible pixel counts
    is_target: np.ndarray  # (N,) bool
    image_wh: tuple[int, int]  # (width, height) of the frame

    @property
    def target_index(self) -> int | None:
        hits = np.flatnonzero(self.is_target)
        return int(hits[0]) if hits.size else None


@dataclass(frozen=True)
class SimState:
    dt: float  # seconds per step (0.1: 10 Hz)
    step: int  # steps taken in this episode
    robot: RobotState
    limits: RobotLimits
    robot_radius: float  # metres
    humans: tuple[HumanState, ...]  # the target and the distractors
    grid: OccupancyGrid  # static obstacles only; humans are in ``humans``
    detections: Detections
    split: str  # STT, DT or AT
    instruction: str

    @property
    def target(self) -> HumanState:
        for h in self.humans:
            if h.is_target:
                return h
        raise RuntimeError("no target in this state")  # cannot happen: every episode has one target
