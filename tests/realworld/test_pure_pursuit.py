"""Pure pursuit: waypoints -> (vx, vy, wz), for differential and holonomic bases."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_refertrack.serve.pure_pursuit import PursuitConfig, pure_pursuit


def _line(vx: float, wz: float = 0.0, m: int = 8, dt: float = 0.1) -> np.ndarray:
    """Waypoints of a constant (vx, wz) command, on the exact arc, at dt: (M, 3)."""
    t = dt * np.arange(1, m + 1)
    if wz == 0.0:
        return np.stack([vx * t, 0 * t, 0 * t], axis=1)
    r = vx / wz
    return np.stack([r * np.sin(wz * t), r * (1 - np.cos(wz * t)), wz * t], axis=1)


def test_straight_ahead_recovers_the_speed():
    cmd = pure_pursuit(_line(0.8), PursuitConfig(lookahead_m=0.3))
    assert cmd[0] == pytest.approx(0.8, rel=0.02) and abs(cmd[2]) < 1e-9 and cmd[1] == 0.0


def test_a_left_arc_turns_left_at_about_its_rate():
    cmd = pure_pursuit(_line(0.6, wz=0.5), PursuitConfig(lookahead_m=0.3))
    assert cmd[0] == pytest.approx(0.6, rel=0.05)
    assert cmd[2] == pytest.approx(0.5, rel=0.02)
    right = pure_pursuit(_line(0.6, wz=-0.5), PursuitConfig(lookahead_m=0.3))
    assert right[2] < 0


def test_goal_behind_turns_in_place_and_limits_hold():
    behind = np.array([[-0.2, 0.3, 0.0]] * 8)
    cmd = pure_pursuit(behind, PursuitConfig(max_wz=1.2))
    assert cmd[0] == 0.0 and cmd[2] == pytest.approx(1.2)
    fast = pure_pursuit(_line(5.0), PursuitConfig(max_vx=1.0))
    assert fast[0] == 1.0


def test_holonomic_commands_vy_and_zero_means_stop():
    side = np.array([[0.0, 0.1 * (k + 1), 0.0] for k in range(8)])
    cmd = pure_pursuit(side, PursuitConfig(holonomic=True, lookahead_m=0.3, max_vy=2.0))
    assert cmd[0] == pytest.approx(0.0, abs=1e-9) and cmd[1] == pytest.approx(1.0)
    np.testing.assert_array_equal(pure_pursuit(np.zeros((8, 3))), np.zeros(3))


def test_bad_waypoints_and_configs():
    with pytest.raises(ValueError, match=r"shape \(M, 3\)"):
        pure_pursuit(np.zeros((8, 2)))
    with pytest.raises(ValueError, match="finite"):
        pure_pursuit(np.full((8, 3), np.nan))
    with pytest.raises(ValueError, match="lookahead_m and dt must be > 0"):
        PursuitConfig(lookahead_m=0.0)
