"""The oracle's pure geometry: inflation, A*, densify, lookahead, turn points, PD and smoothing."""

import math

import numpy as np
import pytest

from lerobot_refertrack.expert import geometry as geo
from lerobot_refertrack.sim.scene import line_of_sight, wrap_angle
from lerobot_refertrack.sim.state import OccupancyGrid


def test_inflate_grows_obstacles_by_the_radius():
    occ = np.zeros((21, 21), bool)
    occ[10, 10] = True
    out = geo.inflate(occ, 3)
    assert out[10, 13] and out[13, 10] and not out[10, 14] and not out[13, 13]
    assert geo.inflate(occ, 0).sum() == 1


def test_astar_finds_the_shortest_path_around_a_wall():
    blocked = np.zeros((10, 10), bool)
    blocked[1:10, 5] = True  # a wall with a gap at row 0
    path = geo.astar(blocked, (9, 0), (9, 9))
    assert path is not None and tuple(path[0]) == (9, 0) and tuple(path[-1]) == (9, 9)
    assert not blocked[tuple(path.T)].any()
    assert (np.abs(np.diff(path, axis=0)) <= 1).all()
    cost = sum(math.hypot(*d) for d in np.diff(path, axis=0))
    # (9,0)->(0,4) octile, two straight steps through the gap (no corner cutting at the wall), (0,6)->(9,9) octile
    assert cost == pytest.approx((4 * math.sqrt(2) + 5) + 2 + (3 * math.sqrt(2) + 6), abs=1e-6)
    blocked[0, 5] = True
    assert geo.astar(blocked, (9, 0), (9, 9)) is None


def test_astar_does_not_cut_corners_and_checks_bounds():
    blocked = np.zeros((3, 3), bool)
    blocked[0, 1] = blocked[1, 0] = True
    path = geo.astar(blocked, (0, 0), (1, 1))
    assert path is None  # the only move is a diagonal squeezing between two blocked cells
    with pytest.raises(ValueError, match="outside"):
        geo.astar(blocked, (0, 0), (5, 5))


def test_nearest_free_cell():
    blocked = np.ones((5, 5), bool)
    blocked[4, 4] = False
    assert geo.nearest_free_cell(blocked, (0, 0)) == (4, 4)
    assert geo.nearest_free_cell(blocked, (9, 9)) == (4, 4)  # clamped onto the grid
    assert geo.nearest_free_cell(np.ones((2, 2), bool), (0, 0)) is None


def test_densify_spacing_and_ends():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    d = geo.densify(path, 0.1)
    steps = np.hypot(*np.diff(d, axis=0).T)
    assert np.allclose(steps, 0.1, atol=1e-9)
    np.testing.assert_allclose(d[0], path[0])
    np.testing.assert_allclose(d[-1], path[-1])
    assert geo.densify(np.array([[2.0, 3.0]]), 0.1).shape == (1, 2)
    with pytest.raises(ValueError, match="spacing"):
        geo.densify(path, 0.0)


def test_lookahead_and_turn_point():
    path = geo.densify(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), 0.1)  # 21 points, corner at index 10
    assert geo.closest_index(path, np.array([0.31, 0.05])) == 3
    assert geo.lookahead_index(path, 3, 0.5) == 8
    assert geo.lookahead_index(path, 3, 100.0) == len(path) - 1
    assert geo.turn_index(path, 0, 8, 0.5) == 8  # straight: the lookahead point itself
    assert geo.turn_index(path, 5, 15, 0.5) == 10  # a 90-degree bend: the corner


def test_pd_and_smoothing():
    u = geo.pd_command(np.array([1.0]), None, 2.0, 0.5, 0.1)
    assert u[0] == pytest.approx(2.0)
    u = geo.pd_command(np.array([1.0]), np.array([1.2]), 2.0, 0.5, 0.1)
    assert u[0] == pytest.approx(2.0 - 0.5 * 2.0)  # error shrinking: damping brakes
    prev = np.zeros(3)
    out = geo.smooth_command(prev, np.array([5.0, -5.0, 0.1]), np.array([1.0, 1.0, 1.0]), 0.1, -np.ones(3), np.ones(3))
    np.testing.assert_allclose(out, [0.1, -0.1, 0.1])


def test_frames_and_angles():
    np.testing.assert_allclose(geo.world_to_body(np.array([0.0, 1.0]), math.pi / 2), [1.0, 0.0], atol=1e-12)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_segment_point_distance_and_line_of_sight():
    d = geo.segment_point_distance(
        np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([[1.0, 0.5], [3.0, 0.0], [-1.0, 1.0]])
    )
    np.testing.assert_allclose(d, [0.5, 1.0, math.sqrt(2)])
    occ = np.zeros((10, 10), bool)
    occ[:, 5] = True
    grid = OccupancyGrid(occupied=occ, resolution=0.1, origin=np.zeros(2))  # the oracle's line of sight is the sim's
    assert not line_of_sight(np.array([0.1, 0.5]), np.array([0.9, 0.5]), grid)
    assert line_of_sight(np.array([0.1, 0.5]), np.array([0.4, 0.2]), grid)
    assert not line_of_sight(np.array([0.1, 0.5]), np.array([1.5, 0.5]), grid)  # leaves the grid
    path = geo.densify(np.array([[0.0, 0.0], [2.0, 0.0]]), 0.5)
    assert geo.point_at_distance_from_end(path, 1.2) == 1


def test_nearest_reachable_free_never_crosses_a_wall():
    walls = np.zeros((20, 20), bool)
    walls[:, 10] = True  # a wall down the middle, no gap
    blocked = geo.inflate(walls, 3)  # the robot's margins: columns 7..13
    start = (10, 8)  # in the margin left of the wall
    near = geo.nearest_reachable_free(blocked, ~walls, start)
    assert near is not None and near[1] < 10 and not blocked[near]  # on the robot's side
    anywhere = geo.nearest_free_cell(blocked, (10, 9))
    assert anywhere is not None and not blocked[anywhere]
    sealed = np.ones((5, 5), bool)
    sealed[2, 2] = False
    assert geo.nearest_reachable_free(np.ones((5, 5), bool), ~sealed, (2, 2)) is None


def test_connected():
    blocked = np.zeros((10, 10), bool)
    blocked[:, 5] = True
    assert geo.connected(blocked, (0, 0), (9, 4))
    assert not geo.connected(blocked, (0, 0), (0, 9))
    blocked[7, 5] = False  # a gap
    assert geo.connected(blocked, (0, 0), (0, 9))
    assert not geo.connected(blocked, (0, 5), (0, 9))  # a blocked end
