"""The planner head and the waypoint geometry (pure functions, tested alone).

Convention: body-frame commands ``[vx, vy, wz]`` held for ``dt`` each; waypoint ``j`` is the pose ``(x, y, theta)``
after ``j + 1`` steps, integrated by explicit Euler from the origin (position uses the heading before the step).
So ``waypoints[0] / dt`` recovers the first command exactly. The paper's code integrates M+1 points including the
origin and keeps "8 of 9", reading the command at ``waypoint[1] / dt``: that is the same point, with the origin counted.

``steps`` (``RefertrackConfig.waypoint_steps``) generalises this: waypoint ``j`` is the pose after ``steps[j]``
commands, step 0 being the origin. Ours (tiny) is ``1..M``; the reference's is ``(0, 1, 2, 3, 5, 6, 7, 8)`` (waypoint 0
is the origin, step 4 skipped). The command sent is always the waypoint at step 1, divided by ``dt``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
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


def waypoint_targets(commands: torch.Tensor, dt: float, steps: tuple[int, ...] | None = None) -> torch.Tensor:
    """(..., N, 3) commands -> (..., M, 3) poses after ``steps[j]`` commands (0 = the origin); None = 1..N."""
    poses = integrate_commands(commands, dt)  # (..., N, 3) after 1..N steps
    if steps is None:
        return poses
    if steps[-1] > commands.shape[-2]:
        raise ValueError(f"waypoint steps {list(steps)} need {steps[-1]} commands, got {commands.shape[-2]}")
    with_origin = torch.cat([torch.zeros_like(poses[..., :1, :]), poses], dim=-2)  # (..., N+1, 3), 0 = origin
    return with_origin[..., list(steps), :]


def waypoint_valid(command_is_pad: torch.Tensor, steps: tuple[int, ...]) -> torch.Tensor:
    """(B, N) padded commands -> (B, M) bool: a waypoint is valid when none of the commands it integrates is padding."""
    ok = torch.cumprod((~command_is_pad.bool()).long(), dim=1).bool()  # (B, N) all commands up to n are real
    ok = torch.cat([torch.ones_like(ok[:, :1]), ok], dim=1)  # (B, N+1): step 0 (the origin) is always valid
    return ok[:, list(steps)]


def keyframe_weights(
    target_wp: torch.Tensor,  # (B, M, 3) label waypoints
    velocity: torch.Tensor,  # (B, 3) measured body velocity [vx, vy, wz] at the current frame
    valid: torch.Tensor,  # (B, M) bool, the waypoints that count
    dt: float,
    steps: tuple[int, ...],
    gain: float,
) -> torch.Tensor:
    """(B,) sample weights 1 + gain * e, renormalised to mean 1 over the samples with a valid waypoint.

    e is the RMS pose distance (m and rad, summed over x, y, theta) between the label waypoints and the ones that
    holding ``velocity`` for the horizon gives: what a policy that copies its measured velocity gets wrong.
    """
    held = velocity.unsqueeze(1).expand(-1, steps[-1], -1)  # (B, N, 3) the velocity, held
    dev = ((target_wp - waypoint_targets(held, dt, steps)) ** 2).sum(-1)  # (B, M)
    v = valid.float()
    e = ((dev * v).sum(1) / v.sum(1).clamp(min=1)).sqrt()  # (B,)
    w = 1.0 + gain * e
    counted = v.sum(1) > 0  # (B,)
    mean = (w * counted).sum() / counted.sum().clamp(min=1)
    return w / mean.clamp(min=1e-6)


def waypoints_to_commands(waypoints: torch.Tensor, dt: float, steps: tuple[int, ...] | None = None) -> torch.Tensor:
    """Inverse of ``waypoint_targets``: (..., M, 3) waypoints -> (..., steps[-1], 3) commands.

    Between two known poses ``g`` steps apart the command is held constant (the body-frame displacement over
    ``g * dt``); with consecutive steps (None = 1..M) this is the exact inverse of ``integrate_commands``. A waypoint at
    step 0 is not used: the origin is exact.
    """
    if steps is None:
        steps = tuple(range(1, waypoints.shape[-2] + 1))
    keep = [j for j, s in enumerate(steps) if s > 0]
    poses = waypoints[..., keep, :]  # (..., M', 3) poses after steps > 0
    origin = torch.zeros_like(waypoints[..., :1, :])
    prev = torch.cat([origin, poses[..., :-1, :]], dim=-2)  # pose before each interval
    gaps = torch.tensor([b - a for a, b in zip((0,) + tuple(steps[j] for j in keep[:-1]), (steps[j] for j in keep))])
    span = (gaps.to(waypoints.dtype) * dt).to(waypoints.device)  # (M',) seconds per interval
    d = poses - prev
    c, s = torch.cos(prev[..., 2]), torch.sin(prev[..., 2])
    vx = (c * d[..., 0] + s * d[..., 1]) / span
    vy = (-s * d[..., 0] + c * d[..., 1]) / span
    cmds = torch.stack([vx, vy, d[..., 2] / span], dim=-1)  # (..., M', 3)
    return torch.repeat_interleave(cmds, gaps.to(waypoints.device), dim=-2)  # (..., steps[-1], 3)


def first_command(
    waypoints: torch.Tensor, dt: float, steps: tuple[int, ...] | None = None, horizon: int = 1
) -> torch.Tensor:
    """(..., M, 3) -> (..., 3): the velocity command, the waypoint at step ``horizon`` divided by ``horizon * dt``.

    ``horizon=1`` is the paper's first-step command; a longer one is the plan's mean velocity over that many steps
    (the chord, so a turning plan's forward speed is slightly under its arc speed)."""
    j = horizon - 1 if steps is None else list(steps).index(horizon)
    return waypoints[..., j, :] / (horizon * dt)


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


def winner_take_all(errors: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, K) per-plan losses -> (B, K) loss weights and (B,) the winners (the plan nearest each label).

    The relaxed winner-take-all of multiple-hypothesis prediction (Rupprecht et al. 2017): the winner's loss counts
    ``1 - eps``, each other plan's ``eps / (K - 1)``, so a plan that never wins still learns. K = 1: weight 1."""
    k = errors.shape[-1]
    winner = errors.detach().argmin(-1)  # (B,)
    won = F.one_hot(winner, k).to(errors.dtype)  # (B, K)
    if k == 1:
        return won, winner
    return won * (1.0 - eps) + (1.0 - won) * (eps / (k - 1)), winner


def pick_plan(plans: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, K, M, 3) plans, (B,) plan index per row -> (B, M, 3) that plan of each row."""
    return plans[torch.arange(plans.shape[0], device=plans.device), index]
