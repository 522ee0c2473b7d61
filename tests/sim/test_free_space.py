"""The free-space label: metres of free floor along each image column's bearing, on the static grid."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.sim.free_space import FreeSpaceConfig, free_space
from lerobot_refertrack.sim.state import OccupancyGrid

RES = 0.05


def _room(wall_x: float | None = 2.0, post: tuple[float, float] | None = None) -> OccupancyGrid:
    """A 12 m x 12 m grid centred on the origin, a wall across x = wall_x, optionally a 0.2 m post at ``post``."""
    n = int(12 / RES)
    occ = np.zeros((n, n), bool)
    origin = np.array([-6.0, -6.0])
    grid = OccupancyGrid(occupied=occ, origin=origin, resolution=RES)
    if wall_x is not None:
        occ[:, grid.world_to_cell(np.array([wall_x, 0.0]))[1] :] = True
    if post is not None:
        r, c = grid.world_to_cell(np.asarray(post))
        occ[r - 2 : r + 2, c - 2 : c + 2] = True
    return grid


def _state(grid: OccupancyGrid, yaw: float = 0.0, xy=(0.0, 0.0)) -> SimpleNamespace:
    return SimpleNamespace(grid=grid, robot=SimpleNamespace(position=np.asarray(xy, float), yaw=yaw))


def test_a_wall_ahead_is_at_its_distance_over_the_bearings_cosine():
    cfg = FreeSpaceConfig()
    d = free_space(_state(_room(2.0)), cfg)
    assert d.shape == (schema.FREE_SPACE_COLUMNS,) and d.dtype == np.float32
    expected = np.minimum(2.0 / np.cos(cfg.bearings()), cfg.max_range_m)  # (F,)
    np.testing.assert_allclose(d, expected, atol=2 * RES)
    assert d[len(d) // 2] < d[0] and d[len(d) // 2] < d[-1]  # the wall is nearest straight ahead


def test_facing_away_from_the_wall_is_free_up_to_the_range():
    d = free_space(_state(_room(2.0), yaw=math.pi))
    np.testing.assert_allclose(d, schema.FREE_SPACE_RANGE_M)


def test_a_post_on_the_left_shows_in_the_left_columns_only():
    cfg = FreeSpaceConfig()
    d = free_space(_state(_room(None, post=(1.5, 0.6))), cfg)  # left (+y) of the heading, bearing ~22 deg
    near = np.flatnonzero(d < 2.0)
    assert near.size and (cfg.bearings()[near] > 0).all()  # left of the image = positive bearing = low column index
    assert near.max() < cfg.columns // 2
    mirrored = free_space(_state(_room(None, post=(1.5, -0.6))), cfg)
    right = np.flatnonzero(mirrored < 2.0)
    assert right.size and right.min() >= cfg.columns // 2


def test_leaving_the_grid_counts_as_blocked():
    d = free_space(_state(_room(None), xy=(5.0, 0.0)))  # 1 m from the grid's edge at x = 6
    assert abs(float(d[len(d) // 2]) - 1.0) < 2 * RES


def test_bad_config_values_name_themselves():
    with pytest.raises(ValueError, match="columns >= 1"):
        FreeSpaceConfig(columns=0)
    with pytest.raises(ValueError, match="hfov_deg"):
        FreeSpaceConfig(hfov_deg=180)


def test_on_a_sim_episode_the_label_is_in_range_and_varies(make_env):
    env = make_env("STT")
    env.reset(seed=3)
    seen = []
    for _ in range(20):
        d = free_space(env.unwrapped.sim_state(), FreeSpaceConfig(hfov_deg=env.unwrapped.cfg.hfov_deg))
        assert d.shape == (schema.FREE_SPACE_COLUMNS,) and (d >= 0).all() and (d <= schema.FREE_SPACE_RANGE_M).all()
        seen.append(d)
        env.step(np.array([0.0, 0.0, 1.0], np.float32))  # turn in place: the view sweeps the room
    assert np.ptp(np.stack(seen)) > 0.5
