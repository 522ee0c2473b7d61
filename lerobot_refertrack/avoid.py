"""Free-space steering: a forward command whose drive runs into what a free-space scan shows turns onto the nearest
free bearing, as a robot stack's local planner does with a depth scan (a one-scan Vector Field Histogram, Borenstein
and Koren 1991).

The scan is ``observation.free_space``'s quantity (``sim/free_space.py``): per image column, left to right, the metres
of free floor along that column's bearing. Each column's end (when nearer than the range) is an obstacle point. A ray
at bearing ``b`` is *passable* when no obstacle point lies in the corridor of half-width ``clearance_m`` along it,
within ``need = max(vx * horizon_s, min_check_m) + clearance_m`` of the robot. The command's own ray is the chord of
its arc over ``horizon_s``: ``b = wz * horizon_s / 2``. Then, per env:

- backing up, creeping (``vx <= command_min``), a ray beyond the outer columns (nothing seen there) or a passable
  ray: the command is sent as it is;
- else the passable column bearing nearest to it wins, and the yaw rate becomes the one whose chord points there
  (``wz = 2 b / horizon_s``), the forward speed kept;
- no passable column: no forward drive, and a turn at ``blocked_turn_rate`` towards the side with more free floor.

Batched over B envs and stateless::

    cmd, steered = steer(cmd, free_m, bearings, SteerConfig())   # (B, 3), (B, F) m, (F,) rad -> (B, 3), (B,) bool

The side with more free floor can flip as the robot turns, and a turn in place that flips every step goes nowhere.
``HeldSteering`` keeps one side per env (``hold_turn``, a hysteresis as VFH+'s): a turn in place, once begun, keeps
its side until a forward command is sent::

    held = HeldSteering(SteerConfig(hold_turn=True), batch_size=B)
    cmd, steered = held(cmd, free_m, bearings)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SteerConfig:
    horizon_s: float = 1.0  # s of the command's drive that must be free
    clearance_m: float = 0.35  # m: the robot's radius (0.25 in the sim) plus a margin, either side of the ray
    min_check_m: float = 0.5  # m: at least this much drive is checked, even for a slow command
    command_min: float = 0.05  # m/s: a forward command at or below this is not steered
    blocked_turn_rate: float = 1.0  # rad/s: the turn in place when no column is passable
    range_m: float = 4.0  # m: the scan's ceiling (a column at it shows no obstacle)
    hold_turn: bool = False  # HeldSteering: a turn in place keeps its side until a forward command is sent

    def __post_init__(self) -> None:
        for name in ("horizon_s", "clearance_m", "min_check_m", "command_min", "blocked_turn_rate", "range_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"free-space steering's {name} must be a finite number > 0, got {value}")


def passable(free_m: np.ndarray, bearings: np.ndarray, rays: np.ndarray, need_m: np.ndarray, config: SteerConfig):
    """(B, F) metres per column, (F,) their bearings, (B, R) ray bearings, (B,) metres of drive -> (B, R) bool: no
    obstacle point within ``clearance_m`` of the ray and ``need_m + clearance_m`` along it."""
    obstacle = free_m < config.range_m - 1e-3  # (B, F): a column that ends before the range shows something
    rel = bearings[None, None, :] - rays[:, :, None]  # (B, R, F) each obstacle's bearing from each ray
    along = free_m[:, None, :] * np.cos(rel)  # (B, R, F)
    lateral = np.abs(free_m[:, None, :] * np.sin(rel))  # (B, R, F)
    reach = (need_m + config.clearance_m)[:, None, None]  # (B, 1, 1)
    hits = obstacle[:, None, :] & (lateral < config.clearance_m) & (along < reach) & (along > -config.clearance_m)
    return ~hits.any(-1)


def steer(
    command: np.ndarray, free_m: np.ndarray, bearings: np.ndarray, config: SteerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3) commands [vx, vy, wz], (B, F) free metres per column, (F,) column bearings (rad, left positive) ->
    the (B, 3) commands to send and (B,) bool: which were changed."""
    out, checked, _ = _steer(command, free_m, bearings, config, None)
    return out, checked


def _steer(
    command: np.ndarray, free_m: np.ndarray, bearings: np.ndarray, config: SteerConfig, side: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``steer``, with ``side`` (B,) the turn-in-place side to keep where it is not 0 (+1 left, -1 right; None: the
    side with more free floor everywhere). Also returns (B,) the side each env turned in place to, 0 where it did
    not."""
    command = np.asarray(command, dtype=np.float64)
    free_m = np.asarray(free_m, dtype=np.float64)
    bearings = np.asarray(bearings, dtype=np.float64)
    b = command.shape[0]
    if command.shape != (b, 3) or free_m.ndim != 2 or free_m.shape[0] != b or free_m.shape[1] != bearings.shape[0]:
        raise ValueError(
            f"free-space steering expects (B, 3) commands, (B, F) free space and (F,) bearings, got "
            f"{command.shape}, {free_m.shape} and {bearings.shape}"
        )
    if not np.isfinite(free_m).all():
        raise ValueError(f"free-space steering: the free space must be finite metres, got {free_m.tolist()}")
    c = config
    vx, wz = command[:, 0], command[:, 2]  # (B,)
    own = wz * c.horizon_s / 2  # (B,) the chord bearing of the command's arc
    need = np.maximum(vx * c.horizon_s, c.min_check_m)  # (B,)
    rays = np.concatenate([own[:, None], np.broadcast_to(bearings, (b, bearings.shape[0]))], axis=1)  # (B, 1+F)
    ok = passable(free_m, bearings, rays, need, c)  # (B, 1+F)
    in_view = np.abs(own) <= np.abs(bearings).max()  # (B,) within the outer columns' bearings
    checked = (vx > c.command_min) & in_view & ~ok[:, 0]  # (B,) driving on into something the scan shows
    out = command.copy()
    gap = np.where(ok[:, 1:], np.abs(bearings[None] - own[:, None]), np.inf)  # (B, F) to each passable column
    best = gap.argmin(1)  # (B,)
    found = np.isfinite(gap[np.arange(b), best])  # (B,)
    turn = checked & found
    out[turn, 2] = 2.0 * bearings[best[turn]] / c.horizon_s
    stuck = checked & ~found
    left = (free_m * (bearings[None] > 0)).sum(1) - (free_m * (bearings[None] < 0)).sum(1)  # (B,) more free: > 0
    freer = np.where(left >= 0, 1.0, -1.0)  # (B,)
    kept = freer if side is None else np.where(side != 0, side, freer)  # (B,) a held side wins over the freer one
    turned = np.where(stuck, kept, 0.0)  # (B,)
    out[stuck, 0] = 0.0
    out[stuck, 2] = c.blocked_turn_rate * turned[stuck]
    return out, checked, turned


class HeldSteering:
    """``steer`` for B envs with a memory: with ``config.hold_turn``, each env's turn in place keeps the side it began
    on until a forward command (``vx > command_min``) is sent; without it, ``steer`` as it is. ``reset()`` forgets."""

    def __init__(self, config: SteerConfig, batch_size: int) -> None:
        self.config, self.batch_size = config, batch_size
        self.side = np.zeros(batch_size)  # (B,) +1 left, -1 right, 0 no turn in place held

    def reset(self) -> None:
        self.side[:] = 0.0

    def __call__(self, command: np.ndarray, free_m: np.ndarray, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not self.config.hold_turn:
            return steer(command, free_m, bearings, self.config)
        out, checked, turned = _steer(command, free_m, bearings, self.config, self.side)
        driving = out[:, 0] > self.config.command_min  # (B,) a forward command goes out: the turn is over
        self.side = np.where(turned != 0, turned, np.where(driving, 0.0, self.side))
        return out, checked
