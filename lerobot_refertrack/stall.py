"""Stall recovery: a robot that drives forward and does not move backs out, as the oracle does and as a navigation
stack's progress checker would (Nav2's "BackUp" recovery).

A step is *stalled* when the command the robot was last sent drives forward (``vx > command_min``) and the measured
forward speed of the frame that follows is below ``speed_max``: a wall or low furniture holds the base. After
``detect_steps`` stalled steps in a row, the next ``backout_steps`` commands are replaced by a straight back-out at
``backout_speed`` (``vy = 0``), keeping the follower's own yaw rate, so that it turns while it backs away; then the
follower drives again. The defaults are the oracle's own unstick rule (``expert/oracle.py``: ``stuck_steps``,
``unstick_steps``, its 0.2 m/s command and 0.05 m/s motion thresholds and its 0.5 m/s back-out), not tuned on the val
suites. It wraps any follower, batched over B envs::

    guard = StallRecovery(StallRecoveryConfig(), batch_size=B)
    guard.reset()                                   # new episodes
    cmd = guard(cmd, measured)                      # (B, 3) commands, (B, 3) measured [vx, vy, wz] -> (B, 3)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StallRecoveryConfig:
    detect_steps: int = 3  # stalled steps in a row before backing out (the oracle's stuck_steps)
    backout_steps: int = 4  # commands replaced by the back-out (the oracle's unstick_steps); 0 = off
    command_min: float = 0.2  # m/s: a last command above this drives forward
    speed_max: float = 0.05  # m/s: a measured |vx| below this is no motion
    backout_speed: float = 0.5  # m/s backwards during the back-out

    def __post_init__(self) -> None:
        if self.detect_steps < 1 or self.backout_steps < 0:
            raise ValueError(
                f"stall recovery needs detect_steps >= 1 and backout_steps >= 0, got {self.detect_steps}, "
                f"{self.backout_steps}"
            )
        for name in ("command_min", "speed_max", "backout_speed"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"stall recovery's {name} must be a finite number > 0 m/s, got {value}")

    def stalled(self, last_vx: np.ndarray, measured_vx: np.ndarray) -> np.ndarray:
        """(B,) last forward commands, (B,) measured forward speeds -> (B,) bool: driving forward, not moving."""
        return (np.asarray(last_vx) > self.command_min) & (np.abs(np.asarray(measured_vx)) < self.speed_max)


class StallRecovery:
    """Per-env counters of stalled steps and back-out steps left; ``__call__`` filters one step's commands."""

    def __init__(self, config: StallRecoveryConfig, batch_size: int) -> None:
        self.config = config
        self.batch_size = int(batch_size)
        self.reset()

    def reset(self) -> None:
        b = self.batch_size
        self.stalled = np.zeros(b, dtype=np.int64)  # (B,) stalled steps in a row
        self.backing = np.zeros(b, dtype=np.int64)  # (B,) back-out commands still to send
        self.last_command = np.zeros((b, 3), dtype=np.float64)  # (B, 3) what each env was last sent

    def __call__(self, command: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """(B, 3) the follower's commands, (B, 3) the measured velocity of this frame -> (B, 3) the commands to send."""
        command = np.asarray(command, dtype=np.float64)
        measured = np.asarray(measured, dtype=np.float64)
        want = (self.batch_size, 3)
        if command.shape != want or measured.shape != want:
            raise ValueError(
                f"stall recovery expects (B, 3) commands and measured velocities with B={self.batch_size}, got "
                f"{command.shape} and {measured.shape}"
            )
        if not np.isfinite(measured).all():
            raise ValueError(f"stall recovery: the measured velocity must be finite, got {measured.tolist()}")
        c = self.config
        stalled = c.stalled(self.last_command[:, 0], measured[:, 0])  # (B,)
        self.stalled = np.where(stalled, self.stalled + 1, 0)
        start = (self.stalled >= c.detect_steps) & (self.backing == 0)
        self.backing = np.where(start, c.backout_steps, self.backing)
        self.stalled = np.where(start, 0, self.stalled)
        out = command.copy()
        back = self.backing > 0  # (B,)
        out[back, 0] = -c.backout_speed
        out[back, 1] = 0.0  # the yaw rate stays the follower's
        self.backing = np.maximum(self.backing - 1, 0)
        self.last_command = out
        return out
