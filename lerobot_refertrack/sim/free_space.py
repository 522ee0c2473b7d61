"""Free space per image column: how far the robot could drive along each column's bearing before a static obstacle.

A label for an auxiliary loss (``RefertrackConfig.aux_free_space_loss_weight``), after Mirowski et al. 2017
("Learning to navigate in complex environments", auxiliary depth): the diagnosed failure of the tiny policy is
driving at the target into furniture the camera shows, which nothing in the waypoint labels names directly.

Column ``c`` of ``F`` is the pinhole bearing of the image column centre ``u = (c + 0.5) / F`` (left of the image =
counter-clockwise, positive yaw); the ray starts at the robot's centre (the camera's, ``world.py``) and is marched on
the static occupancy grid (walls and furniture, low ones included; people are not obstacles here). The distance is
metres along the ray to the first occupied cell (or the grid's edge), clipped at ``max_range_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.perception.floor import column_bearings
from lerobot_refertrack.sim.state import SimState


@dataclass(frozen=True)
class FreeSpaceConfig:
    columns: int = schema.FREE_SPACE_COLUMNS  # rays across the image, left to right
    max_range_m: float = schema.FREE_SPACE_RANGE_M  # distances are clipped here (the label's ceiling)
    hfov_deg: float = 90.0  # the sim camera's horizontal field of view (SimConfig.hfov_deg)
    step_cells: float = 0.5  # march step, in grid cells

    def __post_init__(self) -> None:
        if self.columns < 1 or self.max_range_m <= 0 or not 0 < self.hfov_deg < 180 or self.step_cells <= 0:
            raise ValueError(
                f"FreeSpaceConfig needs columns >= 1, max_range_m > 0, 0 < hfov_deg < 180 and step_cells > 0, got "
                f"{self.columns}, {self.max_range_m}, {self.hfov_deg}, {self.step_cells}"
            )

    def bearings(self) -> np.ndarray:
        """(F,) radians relative to the robot's heading, left (positive) to right."""
        return column_bearings(self.columns, self.hfov_deg)


def free_space(state: SimState, config: FreeSpaceConfig = FreeSpaceConfig()) -> np.ndarray:
    """(F,) float32 metres of free floor along each image column's bearing, in [0, max_range_m]."""
    grid = state.grid
    step = config.step_cells * grid.resolution
    s = np.arange(1, int(np.ceil(config.max_range_m / step)) + 1) * step  # (S,) distances along a ray
    s = np.minimum(s, config.max_range_m)
    heading = float(state.robot.yaw) + config.bearings()  # (F,) world-frame ray directions
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)  # (F, 2)
    points = np.asarray(state.robot.position, dtype=np.float64) + s[None, :, None] * direction[:, None]  # (F, S, 2)
    cells = grid.world_to_cell(points)  # (F, S, 2)
    inside = grid.in_bounds(cells)  # (F, S)
    rc = np.clip(cells, 0, np.array(grid.shape) - 1)
    hit = ~inside | grid.occupied[rc[..., 0], rc[..., 1]]  # (F, S)
    first = np.where(hit.any(1), hit.argmax(1), -1)  # (F,) index of the first blocked sample, -1: none
    dist = np.where(first >= 0, s[np.maximum(first, 0)] - step, config.max_range_m)  # the last free sample
    return np.clip(dist, 0.0, config.max_range_m).astype(np.float32)
