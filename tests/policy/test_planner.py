"""Waypoint geometry: pure functions, and the head's bounded output."""

import math

import pytest
import torch

from lerobot_refertrack.policy.planner import (
    PlannerHead,
    first_command,
    integrate_commands,
    waypoint_targets,
    waypoints_to_commands,
)


def test_straight_line_and_turn():
    dt = 0.1
    wp = integrate_commands(torch.tensor([[1.0, 0.0, 0.0]] * 3), dt)
    assert torch.allclose(wp, torch.tensor([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]))
    # turn in place by pi/2 per step, then drive forward: the second step moves along +y
    wp = integrate_commands(torch.tensor([[0.0, 0.0, math.pi / 2 / dt], [1.0, 0.0, 0.0]]), dt)
    assert torch.allclose(wp[0], torch.tensor([0.0, 0.0, math.pi / 2]), atol=1e-6)
    assert torch.allclose(wp[1], torch.tensor([0.0, 0.1, math.pi / 2]), atol=1e-6)


def test_lateral_command_is_body_frame():
    wp = integrate_commands(torch.tensor([[0.0, 1.0, 0.0]]), 0.5)
    assert torch.allclose(wp[0], torch.tensor([0.0, 0.5, 0.0]))


def test_round_trip_and_first_command():
    gen = torch.Generator().manual_seed(0)
    cmds = torch.randn(5, 8, 3, generator=gen)
    wp = integrate_commands(cmds, 0.1)
    assert torch.allclose(waypoints_to_commands(wp, 0.1), cmds, atol=1e-5)
    assert torch.allclose(first_command(wp, 0.1), cmds[:, 0], atol=1e-6)  # waypoint[0] / dt is the first command


def test_bad_shape():
    with pytest.raises(ValueError, match="vx, vy, wz"):
        integrate_commands(torch.zeros(4, 2), 0.1)


def test_head_bounded_per_axis():
    head = PlannerHead(16, 4, (2.0, 1.0, 0.5))
    with torch.no_grad():
        head.net[-1].bias.fill_(100.0)  # saturate tanh
    out = head(torch.randn(3, 16))
    assert out.shape == (3, 4, 3)
    assert torch.allclose(out[..., 0], torch.full((3, 4), 2.0)) and torch.allclose(out[..., 2], torch.full((3, 4), 0.5))


def test_a_longer_command_horizon_is_the_plans_mean_velocity():
    cmds = torch.tensor([[[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # braking (1, 4, 3)
    wp = waypoint_targets(cmds, 0.1)  # (1, 4, 3)
    torch.testing.assert_close(first_command(wp, 0.1), cmds[:, 0])  # horizon 1: the first command
    torch.testing.assert_close(
        first_command(wp, 0.1, horizon=4), torch.tensor([[1.5 / 4, 0.0, 0.0]])
    )  # 0.15 m in 0.4 s
    torch.testing.assert_close(first_command(wp, 0.1, (1, 2, 4, 8), horizon=4), wp[:, 2] / 0.4)  # by step, not index


def test_command_horizon_must_be_a_waypoint_step():
    from refertrack_testlib import tiny_config

    assert tiny_config(num_waypoints=4, command_horizon=4).command_horizon == 4
    for bad in (0, 5):
        with pytest.raises(ValueError, match="command_horizon must be one of the waypoint steps"):
            tiny_config(num_waypoints=4, command_horizon=bad)
