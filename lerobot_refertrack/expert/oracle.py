"""The oracle expert: follows the target from the simulator state alone (no pixels), as the paper's expert does.

Each step:
1. goal: a point ``follow_distance`` behind the target (behind its walking direction when the robot is behind it,
   otherwise on the line from the target to the robot, so the robot never has to pass the target);
2. A* on the occupancy grid inflated by the robot radius (other people and the target itself as round obstacles)
   from the robot to that goal, densified;
3. a lookahead point on the path; on a large turn, the path point at the corner instead;
4. back up when the target is closer than ``backup_distance``;
5. a PD law on the remaining path length and the heading (facing the target: the camera must keep it in view), the
   target's velocity as feed-forward, then acceleration smoothing within the robot's limits.

Usage::

    expert = OracleExpert()
    expert.reset()
    action = expert.act(env.unwrapped.sim_state())   # (3,) float32 body-frame [vx, vy, wz]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_refertrack.expert import geometry as geo
from lerobot_refertrack.sim.scene import line_of_sight, path_length, wrap_angle


@dataclass
class OracleConfig:
    follow_distance: float = 1.2  # m: the goal lies this far behind the target (the paper's ~1.2 m)
    backup_distance: float = 0.9  # m: closer to the target than this, the robot backs up
    backup_gain: float = 1.5  # m/s per m: backing speed per metre inside backup_distance
    goal_tolerance: float = 0.15  # m: within this of the goal, translation stops (only turning)
    inflation_margin: float = 0.15  # m added to the robot radius when inflating (slack for the sim's half-cell test)
    human_clearance: float = 0.15  # m added to a distractor's radius + robot radius to block it in the plan
    view_clearance: float = 0.1  # m added to a person's radius when testing whether it hides the target
    target_clearance: float = 0.75  # m around the target's centre blocked in the plan (collision is 0.5 m)
    path_spacing: float = 0.1  # m between densified path points
    lookahead: float = 0.7  # m along the path to the chased point
    max_turn: float = 0.7  # rad: a bend sharper than this within the lookahead makes the corner the chased point
    replan_every: int = 1  # steps between A* replans (1: every step)
    max_expansions: int = 60_000  # A* node budget per plan; beyond it the robot heads straight for the goal
    kp_lin: float = 1.5  # 1/s: speed per metre of remaining path
    kd_lin: float = 0.1  # s: damping on the change of remaining path length
    kp_ang: float = 2.5  # 1/s: yaw rate per radian of heading error
    kd_ang: float = 0.15  # s: damping on the change of heading error
    feedforward: float = 1.0  # fraction of the target's velocity added to the translation command
    heading_stop: float = 1.2  # rad: a non-holonomic robot does not drive forward beyond this heading error
    accel_scale: float = 1.0  # fraction of the robot's acceleration limits used for smoothing

    def __post_init__(self) -> None:
        if self.follow_distance <= 0 or self.lookahead <= 0 or self.path_spacing <= 0:
            raise ValueError(f"follow_distance, lookahead, path_spacing must be > 0, got {self}")
        if self.backup_distance >= self.follow_distance:
            raise ValueError(
                f"backup_distance ({self.backup_distance}) must be < follow_distance ({self.follow_distance})"
            )
        if self.replan_every < 1:
            raise ValueError(f"replan_every must be >= 1, got {self.replan_every}")


def follow_goal(target_xy: np.ndarray, target_yaw: float, walking: bool, robot_xy: np.ndarray, distance: float):
    """The point ``distance`` behind the target: behind its heading when walking away from the robot's side,
    else on the target-to-robot line. Returns a world ``(2,)`` point."""
    away = robot_xy - target_xy
    n = float(np.hypot(*away))
    line = away / n if n > 1e-6 else -np.array([math.cos(target_yaw), math.sin(target_yaw)])
    back = -np.array([math.cos(target_yaw), math.sin(target_yaw)])
    direction = back if walking and float(back @ line) > 0.0 else line
    return target_xy + distance * direction


def block_discs(blocked: np.ndarray, grid, centres: list[np.ndarray], radii: list[float]) -> np.ndarray:
    """A copy of ``blocked`` with every cell whose centre lies within ``radii[i]`` of ``centres[i]`` (world) set."""
    out = blocked.copy()
    rows, cols = out.shape
    res, origin = float(grid.resolution), np.asarray(grid.origin, dtype=np.float64)
    for c, r in zip(centres, radii):
        # only the cells of the disc's bounding window are tested
        c0 = max(int(np.floor((c[0] - r - origin[0]) / res)), 0)
        c1 = min(int(np.floor((c[0] + r - origin[0]) / res)) + 1, cols)
        r0 = max(int(np.floor((c[1] - r - origin[1]) / res)), 0)
        r1 = min(int(np.floor((c[1] + r - origin[1]) / res)) + 1, rows)
        if r0 >= r1 or c0 >= c1:
            continue
        ys = origin[1] + (np.arange(r0, r1) + 0.5) * res  # (h,) cell-centre y
        xs = origin[0] + (np.arange(c0, c1) + 0.5) * res  # (w,) cell-centre x
        out[r0:r1, c0:c1] |= (ys[:, None] - c[1]) ** 2 + (xs[None, :] - c[0]) ** 2 <= r * r
    return out


class OracleExpert:
    """The privileged controller. ``reset()`` per episode; ``act(state)`` per step."""

    def __init__(self, config: OracleConfig | None = None) -> None:
        self.config = config or OracleConfig()
        self.reset()

    def reset(self) -> None:
        self._static_key = None
        self._static_blocked = None
        self._path: np.ndarray | None = None
        self._steps_since_plan = 0
        self._prev_lin_err: float | None = None
        self._prev_ang_err: float | None = None
        self._prev_cmd = np.zeros(3)
        self.last_info: dict = {}

    def _static(self, state) -> np.ndarray:
        """The inflated static grid, cached per episode (the grid object does not change)."""
        key = id(state.grid.occupied)
        if key != self._static_key:
            r = (state.robot_radius + self.config.inflation_margin) / state.grid.resolution
            self._static_blocked = geo.inflate(state.grid.occupied, r)
            self._static_key = key
        return self._static_blocked

    def _blocked(self, state, with_target: bool) -> np.ndarray:
        """The planning grid: inflated static obstacles, distractors and (optionally) the target as discs."""
        c = self.config
        others = [h for h in state.humans if not h.is_target]
        centres = [h.position for h in others]
        radii = [h.radius + state.robot_radius + c.human_clearance for h in others]
        if with_target:
            centres.append(state.target.position)
            radii.append(c.target_clearance)
        return block_discs(self._static(state), state.grid, centres, radii)

    @staticmethod
    def _leave_margin(blocked: np.ndarray, start: tuple[int, int]) -> tuple[int, int]:
        """The planning start: the robot's cell, or the nearest free cell when it stands in an inflated margin."""
        if not blocked[start]:
            return start
        near = geo.nearest_free_cell(blocked, start)
        return start if near is None else near

    def _sees(self, state, xy: np.ndarray) -> bool:
        """Whether the target is in view from ``xy``: no wall cell and no other person on the line of sight."""
        grid, tgt = state.grid, np.asarray(state.target.position, dtype=np.float64)
        if not line_of_sight(xy, tgt, grid):
            return False
        others = [h for h in state.humans if not h.is_target]
        if not others:
            return True
        centres = np.array([h.position for h in others], dtype=np.float64)  # (P, 2)
        radii = np.array([h.radius for h in others]) + self.config.view_clearance  # (P,)
        return not bool((geo.segment_point_distance(xy, tgt, centres) < radii).any())

    def choose_goal(self, state, walking: bool) -> np.ndarray:
        """The follow point: ``follow_goal`` when it is free and sees the target; otherwise, on the shortest path to the
        target, the last point at least ``follow_distance`` from it that sees it (around the corner that hid it)."""
        c, grid = self.config, state.grid
        p = np.asarray(state.robot.position, dtype=np.float64)
        tgt = np.asarray(state.target.position, dtype=np.float64)
        goal = follow_goal(tgt, float(state.target.yaw), walking, p, c.follow_distance)
        blocked = self._blocked(state, with_target=False)
        cell = grid.world_to_cell(goal)
        free = bool(grid.in_bounds(cell)) and not blocked[cell[0], cell[1]]
        if free and self._sees(state, goal):
            return goal
        rows, cols = blocked.shape
        start = grid.world_to_cell(p)
        start = (min(max(int(start[0]), 0), rows - 1), min(max(int(start[1]), 0), cols - 1))
        end = geo.nearest_free_cell(blocked, tuple(int(v) for v in grid.world_to_cell(tgt)))
        start = self._leave_margin(blocked, start)
        cells = None if end is None else geo.astar(blocked, start, end, c.max_expansions)
        if cells is None or len(cells) < 2:
            return goal
        path = grid.cell_to_world(cells)
        path[-1] = tgt
        dense = geo.densify(path, c.path_spacing)
        # walking back from the target: the first path point at least follow_distance away (straight line) that sees
        # the target; the point follow_distance of path before it when none does
        far = np.hypot(dense[:, 0] - tgt[0], dense[:, 1] - tgt[1]) >= c.follow_distance
        for i in np.flatnonzero(far)[::-1]:
            if self._sees(state, dense[i]):
                return dense[i]
        return dense[geo.point_at_distance_from_end(dense, c.follow_distance)]

    def plan(self, state, goal_xy: np.ndarray) -> np.ndarray:
        """A densified world path ``(M, 2)`` from the robot to the free cell nearest ``goal_xy`` (straight line when
        A* finds none)."""
        c, grid = self.config, state.grid
        blocked = self._blocked(state, with_target=True)
        start = tuple(int(v) for v in grid.world_to_cell(state.robot.position))
        rows, cols = blocked.shape
        start = (min(max(start[0], 0), rows - 1), min(max(start[1], 0), cols - 1))
        start = self._leave_margin(blocked, start)
        goal_cell = tuple(int(v) for v in grid.world_to_cell(goal_xy))
        goal = geo.nearest_free_cell(blocked, goal_cell)
        cells = None if goal is None else geo.astar(blocked, start, goal, c.max_expansions)
        if cells is None:
            pts = np.stack([state.robot.position, goal_xy])
        else:
            pts = grid.cell_to_world(cells)
            pts[0] = state.robot.position
            if len(pts) > 1 and goal == goal_cell:  # the goal itself is free: end exactly on it
                pts[-1] = goal_xy
        return geo.densify(pts, c.path_spacing)

    def act(self, state) -> np.ndarray:
        """The body-frame velocity command ``(3,)`` float32 [vx, vy, wz] for this state."""
        c = self.config
        robot, tgt, lim, dt = state.robot, state.target, state.limits, state.dt
        p = np.asarray(robot.position, dtype=np.float64)
        to_target = np.asarray(tgt.position, dtype=np.float64) - p
        dist = float(np.hypot(*to_target))
        walking = tgt.status == "walking" and float(np.hypot(*tgt.velocity)) > 0.05
        goal = self.choose_goal(state, walking)

        if self._path is None or self._steps_since_plan >= c.replan_every:
            self._path = self.plan(state, goal)
            self._steps_since_plan = 0
        self._steps_since_plan += 1
        path = self._path
        i0 = geo.closest_index(path, p)
        remaining = path_length(path[i0:]) + float(np.hypot(*(path[i0] - p)))
        i_look = geo.lookahead_index(path, i0, c.lookahead)
        i_chase = geo.turn_index(path, i0, i_look, c.max_turn)
        chase = path[i_chase] if i_chase > i0 or len(path) == 1 else path[min(i0 + 1, len(path) - 1)]

        holonomic = float(lim.max_velocity[1]) > 1e-6
        face_target = math.atan2(to_target[1], to_target[0])
        to_chase = chase - p
        chase_heading = math.atan2(to_chase[1], to_chase[0]) if np.hypot(*to_chase) > 1e-6 else face_target
        # A holonomic base drives along the path while its camera keeps the target centred. A differential one
        # turns towards the chased point while travelling, and towards the target once it is there.
        travelling = remaining > c.goal_tolerance and dist >= c.backup_distance
        desired_yaw = chase_heading if (travelling and not holonomic) else face_target
        ang_err = wrap_angle(desired_yaw - float(robot.yaw))
        wz = float(geo.pd_command(np.array([ang_err]), self._maybe(self._prev_ang_err), c.kp_ang, c.kd_ang, dt)[0])
        self._prev_ang_err = ang_err

        tgt_vel_body = geo.world_to_body(np.asarray(tgt.velocity, float), float(robot.yaw)) * c.feedforward
        if dist < c.backup_distance:
            mode = "backup"
            away = geo.world_to_body(-to_target / max(dist, 1e-6), float(robot.yaw))
            v = away * c.backup_gain * (c.backup_distance - dist) + np.minimum(tgt_vel_body, 0.0)
            if remaining > c.goal_tolerance:  # the follow point lies elsewhere (e.g. where the target is in view)
                v = v + geo.world_to_body(to_chase / max(float(np.hypot(*to_chase)), 1e-6), float(robot.yaw)) * (
                    c.kp_lin * remaining
                )
            self._prev_lin_err = None
        elif remaining <= c.goal_tolerance:
            mode = "hold"
            v = tgt_vel_body if walking else np.zeros(2)
            self._prev_lin_err = None
        else:
            mode = "follow"
            speed = float(
                geo.pd_command(np.array([remaining]), self._maybe(self._prev_lin_err), c.kp_lin, c.kd_lin, dt)[0]
            )
            self._prev_lin_err = remaining
            direction = geo.world_to_body(to_chase / max(float(np.hypot(*to_chase)), 1e-6), float(robot.yaw))
            v = direction * max(speed, 0.0) + tgt_vel_body * (direction @ tgt_vel_body > 0)
        if not holonomic:
            fwd = float(v[0]) if mode == "backup" else float(np.hypot(*v)) * max(0.0, math.cos(ang_err))
            if mode != "backup" and abs(ang_err) > c.heading_stop:
                fwd = 0.0
            v = np.array([fwd, 0.0])

        desired = np.array([v[0], v[1], wz])
        high = np.asarray(lim.max_velocity, dtype=np.float64)
        low = np.array([float(lim.min_vx), -high[1], -high[2]])
        # A saturated translation keeps its direction: scale both axes, not each alone.
        lin = desired[:2]
        scale = 1.0
        for k in range(2):
            bound = high[k] if lin[k] >= 0 else -low[k]
            if abs(lin[k]) > bound > 0:
                scale = min(scale, bound / abs(lin[k]))
        desired[:2] = lin * scale
        cmd = geo.smooth_command(
            self._prev_cmd, desired, np.asarray(lim.max_acceleration) * c.accel_scale, dt, low, high
        )
        self._prev_cmd = cmd
        self.last_info = {"mode": mode, "distance": dist, "remaining": remaining, "goal": goal, "chase": chase}
        return cmd.astype(np.float32)

    @staticmethod
    def _maybe(value: float | None) -> np.ndarray | None:
        return None if value is None else np.array([value])
