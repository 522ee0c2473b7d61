"""The planner head and the waypoint geometry (pure functions, tested alone).

Convention: body-frame commands ``[vx, vy, wz]`` held for ``dt`` each; waypoint ``j`` is the pose ``(x, y, theta)``
after ``j + 1`` steps, integrated by explicit Euler from the origin (position uses the heading before the step).
So ``waypoints[0] / dt`` recovers the first command exactly. The paper's code integrates M+1 points including the
origin and keeps "8 of 9", reading the command at ``waypoint[1] / dt``: that is the same point, with the origin counted.
"""

from __future__ import annotations

import torch
from torch import nn


def integrate_commands(commands: torch.Tensor, dt: float) -> torch.Tensor:
    """(..., M, 3) commands [vx, vy, wz] -> (..., M, 3) waypoints [x, y, theta] (pose after j+1 steps)."""
    if commands.shape[-1] != 3:
        raise ValueError(f"commands must end in 3 values [vx, vy, wz], got shape {tuple(commands.shape)}")
    vx, vy, wz = commands.unbind(-1)  # (..., M)
    theta_after = torch.cumsum(wz * dt, dim=-1)  # (..., M)
    theta_before = theta_after - wz * dt
    dx = (vx * torch.cos(theta_before) - vy * torch.sin(theta_before)) * dt
    dy = (vx * torch.sin(theta_before) + vy * torch.cos(theta_before)) * dt
    return torch.stack([torch.cumsum(dx, -1), torch.cumsum(dy, -1), theta_after], dim=-1)


def waypoints_to_commands(waypoints: torch.Tensor, dt: float) -> torch.Tensor:
    """Exact inverse of ``integrate_commands``: (..., M, 3) waypoints -> (..., M, 3) commands."""
    origin = torch.zeros_like(waypoints[..., :1, :])
    prev = torch.cat([origin, waypoints[..., :-1, :]], dim=-2)  # pose before each step
    d = waypoints - prev
    c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
    vx = (c * d[..., 0] + s * d[..., 1]) / dt
    vy = (-s * d[..., 0] + c * d[..., 1]) / dt
    return torch.stack([vx, vy, d[..., 2] / dt], dim=-1)


def first_command(waypoints: torch.Tensor, dt: float) -> torch.Tensor:
    """(..., M, 3) -> (..., 3): the velocity command of the first step, waypoint[0] / dt."""
    return waypoints[..., 0, :] / dt


class PlannerHead(nn.Module):
    """LN, Linear(D, 2D), GELU, Linear(2D, 2D), GELU, Linear(2D, M*3), tanh, scaled per axis (x, y, theta)."""

    def __init__(self, d_model: int, num_waypoints: int, scale: tuple[float, float, float]):
        super().__init__()
        self.m = num_waypoints
        self.net = nn.Sequential(
            nn.LayerNorm(d_model),
            nn.Linear(d_model, 2 * d_model),
            nn.GELU(),
            nn.Linear(2 * d_model, 2 * d_model),
            nn.GELU(),
            nn.Linear(2 * d_model, num_waypoints * 3),
        )
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32), persistent=False)

    def forward(self, h_act: torch.Tensor) -> torch.Tensor:
        """(B, D) hidden state at <act> -> (B, M, 3) waypoints."""
        out = torch.tanh(self.net(h_act.float())).view(-1, self.m, 3)
        return out * self.scale
