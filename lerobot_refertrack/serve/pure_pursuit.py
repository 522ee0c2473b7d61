"""Pure pursuit: the policy's body-frame waypoints -> a base velocity command ``(vx, vy, wz)`` (pure numpy).

Waypoints are ``(M, 3)`` rows ``(x, y, theta)`` in the robot frame at the current instant (x forward, y left, theta
counter-clockwise), waypoint ``k`` (1-based) reached at ``k * dt`` s. The goal is the first waypoint at least
``lookahead_m`` away (else the last one); its time sets the speed.
- differential drive (``holonomic=False``): ``v = arc / t`` toward the goal on the circle through it,
  ``wz = v * kappa`` with ``kappa = 2 y / d^2``; a goal behind the robot turns it in place.
- holonomic (``holonomic=True``, e.g. LeKiwi): ``vx = x / t``, ``vy = y / t``, ``wz = theta / t``.
Every output is clipped to the limits; all-zero waypoints (the policy's ``<NO_EXIST>`` stop) give zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PursuitConfig:
    lookahead_m: float = 0.5  # distance of the goal waypoint
    dt: float = 0.1  # s between waypoints (the policy's config.dt)
    max_vx: float = 1.0  # m/s forward limit
    min_vx: float = 0.0  # m/s backward limit (<= 0)
    max_vy: float = 0.5  # m/s lateral limit (holonomic only)
    max_wz: float = 1.5  # rad/s yaw-rate limit
    holonomic: bool = False  # True: also command vy

    def __post_init__(self) -> None:
        if self.lookahead_m <= 0 or self.dt <= 0:
            raise ValueError(f"lookahead_m and dt must be > 0, got {self.lookahead_m} and {self.dt}")
        if self.max_vx < 0 or self.min_vx > 0 or self.max_vy < 0 or self.max_wz < 0:
            raise ValueError(
                f"limits must satisfy max_vx, max_vy, max_wz >= 0 >= min_vx; got {self.max_vx}, {self.max_vy}, "
                f"{self.max_wz}, {self.min_vx}"
            )


def pure_pursuit(waypoints: np.ndarray, config: PursuitConfig | None = None) -> np.ndarray:
    """(M, 3) body-frame waypoints -> (3,) command [vx, vy, wz] in m/s, m/s, rad/s."""
    c = config or PursuitConfig()
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != 3 or len(wp) == 0:
        raise ValueError(f"waypoints must have shape (M, 3) (x, y, theta), M >= 1; got {wp.shape}")
    if not np.isfinite(wp).all():
        raise ValueError(f"waypoints must be finite, got {wp.tolist()}")
    dist = np.hypot(wp[:, 0], wp[:, 1])  # (M,)
    if dist.max() < 1e-6 and np.abs(wp[:, 2]).max() < 1e-6:
        return np.zeros(3)
    far = np.flatnonzero(dist >= c.lookahead_m)
    k = int(far[0]) if far.size else len(wp) - 1
    x, y, th = wp[k]
    t = (k + 1) * c.dt
    if c.holonomic:
        cmd = np.array([x / t, y / t, th / t])
    else:
        d2 = x * x + y * y
        if d2 < 1e-12:
            cmd = np.array([0.0, 0.0, th / t])
        elif x <= 0.0:  # the goal is beside or behind: turn in place toward it
            cmd = np.array([0.0, 0.0, np.sign(y or 1.0) * c.max_wz])
        else:
            kappa = 2.0 * y / d2  # curvature of the circle through the goal, tangent to the heading
            chord = np.sqrt(d2)
            arc = chord if abs(kappa) < 1e-9 else 2.0 * np.arcsin(min(1.0, chord * abs(kappa) / 2.0)) / abs(kappa)
            v = arc / t
            cmd = np.array([v, 0.0, v * kappa])
            if abs(cmd[2]) > c.max_wz:  # keep the curvature: slow down rather than cut the turn
                cmd *= c.max_wz / abs(cmd[2])
    cmd[0] = np.clip(cmd[0], c.min_vx, c.max_vx)
    cmd[1] = np.clip(cmd[1], -c.max_vy, c.max_vy) if c.holonomic else 0.0
    cmd[2] = np.clip(cmd[2], -c.max_wz, c.max_wz)
    return cmd
