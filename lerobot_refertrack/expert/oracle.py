"""The oracle expert: follows the target from the simulator state (and the last frame's ground-truth pixel counts),
with differential commands ``(vx, 0, wz)`` as the paper's expert, plus ``vy`` near the route end and while backing up
(``end_holonomic``, ``backup_holonomic``; ``OracleConfig.holonomic`` strafes everywhere).

Each step:
1. near the route end (the target has finished, or has at most ``end_range`` of route left; the episode ends 5-15
   steps after it stops, and succeeds only with the target shown 1-3 m away): where the camera shows the target well
   within ``end_min``-``end_max`` and the route ends ``end_near_min``-``end_hold_reach`` away, stand still facing it;
   else, out of straight reach, go to and hold a spot on rings round the route's end point that sees it past walls,
   low furniture and people (the target's width included) and keeps out of its way; with a person hiding the target,
   step aside (``sidestep_*``);
2. pursuit: with the target within ``pursuit_range``, in view past walls and people or shown in the last frame
   (``end_pursue_px``), and a free straight line to it (near the route end not needed when nearly there), face it and
   hold ``follow_distance`` (``end_follow`` near the route end, shorter where it is shown small) along the line (PD,
   the target's radial speed as feed-forward);
3. otherwise the shortest path to the target (A* on the grid inflated by the robot radius, distractors as discs,
   unless they close every way or make the path ``people_detour`` longer: people do not block the robot), its goal the
   point nearest the target, ``follow_distance`` away or more, that sees it; a lookahead point on the path (the corner
   on a large turn; never nearer than ``chase_min``), the heading along the path leaning towards a target in line of
   sight where the leaning heading is free for ``bias_clear``; with ``memory_s``, for that long after the target left
   the frame, the path leads instead to where it was last seen, moved on along its velocity then; the planner knows
   the whole map, or (``known_map``) only the walls the camera has shown (over the last ``seen_s``), or none;
4. never faster towards the target than the robot can stop from before ``stop_distance``; back up, facing the
   target, when it is within ``backup_distance`` now or will be within ``safety_s`` on its remaining route walked at
   its top speed (``predict_positions``; not for a target that is not walking at a robot beyond
   ``backup_hold_within``), at its closing speed and more, along a free escape direction, never towards it;
5. a wall contact (forward commanded, no motion) backs the robot out for a few steps, a slide along a wall (measured
   speed below the command) turns it before it drives on; acceleration smoothing within the robot's limits.

Sight tests count walls ``view_margin`` thicker than the grid's cells (the rendered door frames hide more) and only
the grid's opaque cells (``OccupancyGrid.sight_blocked``: walls and tall furniture).

Usage::

    expert = OracleExpert()
    expert.reset()
    action = expert.act(env.unwrapped.sim_state())   # (3,) float32 body-frame [vx, vy, wz]
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from lerobot_refertrack.expert import geometry as geo
from lerobot_refertrack.sim.metrics import visible_px_bounds
from lerobot_refertrack.sim.scene import line_of_sight, path_length, wrap_angle

KNOWN_MAPS = ("full", "seen", "none")


@dataclass
class OracleConfig:
    follow_distance: float = 1.2  # m: the goal lies this far behind the target (the paper's ~1.2 m)
    backup_distance: float = 1.0  # m: the target closer than this (now or within safety_s), the robot backs up ...
    backup_gain: float = 1.5  # m/s per m: ... at the target's closing speed plus this per metre inside follow_distance
    backup_hold_within: float = 1.2  # m: a target predicted within backup_distance but not walking at a robot beyond
    # this distance (turning in place, paused) does not make it back up or stop approaching (the stop cap applies)
    predict_s: float = 2.0  # s of the target's remaining route predicted at its top speed
    safety_s: float = 1.5  # s: the target predicted within backup_distance this soon already makes the robot back up
    reverse_within: float = 1.0  # m: a differential robot reverses (facing the target) to a goal behind it this close
    pursuit_range: float = 3.0  # m: within this, in view and with a free straight line, the robot pursues the target
    straight_margin: float = 0.1  # m added to the robot radius for the straight line of the pursuit
    margin_exit: float = 0.5  # m around a robot standing in an inflated margin opened for its path out
    view_tries: int = 40  # path points tested for a line of sight to the target, from the target back
    view_bias: float = 0.6  # rad: on a path with the target in line of sight, the heading leans this far towards it
    bias_clear: float = 0.6  # m: ... only where a straight drive this far along the leaning heading is free (else the
    # lean steers the robot into the corner the path goes round); 0: always
    stuck_steps: int = 3  # steps of commanded forward motion without moving before the robot backs out ...
    unstick_steps: int = 4  # ... for this many steps
    goal_tolerance: float = 0.15  # m: within this of the goal, translation stops (only turning)
    inflation_margin: float = 0.15  # m added to the robot radius when inflating (slack for the sim's half-cell test)
    human_clearance: float = 0.15  # m added to a distractor's radius + robot radius to block it in the plan
    view_clearance: float = 0.1  # m added to a person's radius when testing whether it hides the target
    path_spacing: float = 0.1  # m between densified path points
    lookahead: float = 0.7  # m along the path to the chased point
    max_turn: float = 0.7  # rad: a bend sharper than this within the lookahead makes the corner the chased point
    chase_min: float = 0.35  # m: a chased point nearer the robot than this gives way to the first path point beyond
    # (a grid path's first cells round a robot in a margin bend every way: chasing them flips forward and reverse)
    people_detour: float = 3.0  # m: a path round the distractors this much longer than the static one is not taken
    # (< 0: the static grid only where the distractors close every way)
    max_expansions: int = 60_000  # A* node budget per plan; beyond it the robot heads straight for the goal
    kp_lin: float = 1.5  # 1/s: speed per metre of remaining path
    kd_lin: float = 0.1  # s: damping on the change of remaining path length
    kp_ang: float = 2.5  # 1/s: yaw rate per radian of heading error
    kd_ang: float = 0.15  # s: damping on the change of heading error
    feedforward: float = 1.0  # fraction of the target's velocity added to the translation command
    heading_stop: float = 1.2  # rad: a non-holonomic robot does not drive forward beyond this heading error
    accel_scale: float = 1.0  # fraction of the robot's acceleration limits used for smoothing
    # The route end: the target stops at the last point of its route and the episode ends 5-15 steps later, where
    # success needs it facing-visible within 1-3 m. With this little route left, the robot goes to and holds a spot
    # near the end point that sees it (past walls and people, with the target's width) instead of the follow point.
    end_range: float = 2.5  # m of the target's remaining route below which the robot heads for an end spot
    end_radii: tuple[float, ...] = (1.4, 1.7, 2.0)  # m from the route's end point: the candidate spots' rings ...
    end_angles: int = 24  # ... each with this many spots
    end_follow: float = 1.6  # m: the pursuit's distance near the route end (inside the success band of 1-3 m) ...
    end_follow_px: float = 2.0  # x the facing bound: ... shortened (down to follow_distance) where the last frame shows
    # the target less than this, to the distance that would show it this much (pixels fall as 1/d^2); < 0: never
    end_pursue_near: float = 0.3  # m: near the route end, with the target shown and at most this beyond the pursuit's
    # distance, the pursuit needs no free straight line (it barely translates; a robot by a wall fails that test)
    end_min: float = 1.3  # m: the robot's own position is a good end spot from this far from the end point ...
    end_max: float = 2.0  # ... up to this far (a short person's pixels fall below the facing bound beyond ~2.1 m)
    end_view_halfwidth: float = 0.2  # m: a spot sees the end point and the points this far to either side of it
    end_spot_whole: bool = True  # an end spot's sight of the route end counts low furniture as hiding (the legs)
    end_route_clearance: float = 0.7  # m: a spot keeps this far from the target's remaining route (not in its way)
    end_hidden_cost: float = 3.0  # m added to a spot's distance when the robot has no line of sight to it
    end_switch: float = 0.5  # m: the chosen spot is kept unless another is this much cheaper
    end_keep_slack: float = 0.2  # m: a robot already holding at its spot keeps it this far outside the band (sight
    # of the end point's centre only), so that a passing distractor does not send it off
    end_keep_px: float = 1.5  # x the facing bound: the target this visible in the last frame, within the band, holds
    end_release_px: float = 1.05  # x the facing bound: a robot holding that way holds on while the target shows this
    end_keep_max: float = 2.6  # m: ... and up to this far (the pixels still show it: leaving turns the camera away)
    end_shown_m: float = 0.3  # m: the target this near its end point has arrived (then it must be shown)
    view_margin: float = 0.1  # m: walls count this much thicker for sight (the rendered door frames hide more than
    # the grid's cells)
    stop_decel: float = 4.0  # m/s^2: the speed towards the target is capped to stop from it before ...
    stop_distance: float = 1.0  # m: ... this distance (plus the target's speed away)
    block_slip: float = 0.3  # m/s: measured forward speed this far below the last command = slid along a wall ...
    blocked_heading: float = 0.35  # rad: ... then no forward drive until the heading error is below this
    end_pursue_px: float = 1.0  # x the facing bound: near the route end (anywhere with pursue_px_anywhere), the
    # target this visible in the last frame counts as in view for the pursuit (the grid's sight test with its thicker
    # walls may deny it); < 0: never
    end_pursue_keep_px: float = 0.5  # x the facing bound: a robot pursuing that way pursues on while it shows this
    arrived_no_keep: bool = True  # once the target has arrived, the pixel pursuit needs end_pursue_px (no keep)
    pursue_px_anywhere: bool = True  # the pixels count as in view for the pursuit away from the route end too (the
    # grid's thicker walls deny the view past a wall's end right beside the robot)
    end_near_min: float = 1.3  # m: the pixel hold needs the target's route end at least this far from the robot (a
    # target walking its last metres at the robot would stop too close); 0: no such check
    end_hold_reach: float = 2.0  # m: ... and at most this far (a target walking its last metres away from a robot that
    # holds would stop where its pixels fall below the facing bound); < 0: no such check
    backup_no_approach: bool = True  # a differential robot backing up never drives along its heading towards the
    # target (turned away from it, the backing-up velocity's projection on the heading could close in)
    holonomic: bool = False  # False: differential commands (vx, 0, wz) as the paper's expert; True: also vy
    end_holonomic: bool = True  # also vy, near the route end only: the robot faces the target on its way to a spot
    backup_holonomic: bool = True  # also vy while backing up: facing the target, it backs away along the first free
    # direction turned up to escape_turns from straight away (a wall behind it no longer traps it)
    escape_turns: tuple[float, ...] = (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5)  # rad from straight away, in this order
    sidestep_speed: float = 1.0  # m/s across the line of sight, near the route end, away from a person hiding the
    # target (holonomic there), while the frame shows it below the facing bound ...
    sidestep_clearance: float = 0.3  # m: ... and that person stands within its radius plus this of the line
    sidestep_until_px: float = 1.5  # x the facing bound: a robot stepping aside goes on until the frame shows this
    escape_probe: float = 0.5  # m of straight drive that must be free along the chosen direction
    # Memory: for this long after the target left the frame, the out-of-sight path leads to where the robot last saw
    # it (moved on along the velocity it was last seen walking at, times memory_velocity), not to where the map has
    # it; then, or once there, the map's target again. Labels of the first hidden steps then follow from what the
    # robot saw. 0: always the map's target; < 0: never (the expert never reads where a hidden target is).
    memory_s: float = 0.0
    memory_velocity: float = 1.0  # fraction of the last seen velocity the remembered point moves on at
    # What the path planner knows of the walls and furniture: "full" (the map), "seen" (the occupied cells the camera
    # has shown over the last seen_s, the rest taken as free), "none" (no map: every path is the straight line to its
    # goal; walls are met by contact).
    known_map: str = "full"
    seen_s: float = -1.0  # s of frames whose walls "seen" knows: < 0 the whole episode, 0 the current frame only
    view_fov_deg: float = 90.0  # the camera's horizontal field of view ("seen"), as the sim's camera
    view_range: float = 10.0  # m: cells farther than this are not seen

    def __post_init__(self) -> None:
        if self.follow_distance <= 0 or self.lookahead <= 0 or self.path_spacing <= 0:
            raise ValueError(f"follow_distance, lookahead, path_spacing must be > 0, got {self}")
        if self.known_map not in KNOWN_MAPS:
            raise ValueError(f"known_map must be one of {KNOWN_MAPS}, got {self.known_map!r}")
        if not 0 < self.view_fov_deg <= 360 or self.view_range <= 0:
            raise ValueError(
                f"need 0 < view_fov_deg <= 360 and view_range > 0, got {self.view_fov_deg}, {self.view_range}"
            )
        if self.memory_velocity < 0:
            raise ValueError(f"memory_velocity must be >= 0, got {self.memory_velocity}")
        if self.backup_distance >= self.follow_distance:
            raise ValueError(
                f"backup_distance ({self.backup_distance}) must be < follow_distance ({self.follow_distance})"
            )


def parse_overrides(pairs: list[str]) -> OracleConfig:
    """``["field=value", ...]`` -> an ``OracleConfig`` with those fields changed (bool, int, float or tuple of
    floats, as the field's default); a ValueError names an unknown field or a value of the wrong kind."""
    base = OracleConfig()
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(OracleConfig)}
    changes: dict = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"expected FIELD=VALUE with a field of OracleConfig, got {pair!r}")
        default = fields[name]
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false"):
                    raise ValueError
                changes[name] = text.lower() == "true"
            elif isinstance(default, tuple):
                changes[name] = tuple(float(v) for v in text.split(","))
            else:
                changes[name] = type(default)(text)
        except ValueError:
            raise ValueError(f"{name}={text!r}: expected a {type(default).__name__} like {default!r}") from None
    return dataclasses.replace(base, **changes)


def predict_positions(target, horizon_s: float, dt: float) -> np.ndarray:
    """``(M, 2)`` positions of ``target`` (a ``HumanState``) now and every ``dt`` for ``horizon_s`` seconds, walking its
    remaining route at its top speed without pauses or turns in place (the earliest it can get anywhere)."""
    m = int(round(horizon_s / dt)) + 1
    route = np.asarray(target.remaining_route, dtype=np.float64).reshape(-1, 2)
    here = np.asarray(target.position, dtype=np.float64)
    if target.status == "finished" or len(route) < 2 or target.max_speed <= 0:
        return np.repeat(here[None], m, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])  # (N,)
    s = np.minimum(np.arange(m) * target.max_speed * dt, cum[-1])  # (M,)
    return np.stack([np.interp(s, cum, route[:, 0]), np.interp(s, cum, route[:, 1])], axis=1)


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
        self._tight_key = None
        self._tight_blocked = None
        self._view_blocked: dict = {}  # (grid id, whole) -> the inflated sight grid
        self._prev_lin_err: float | None = None
        self._prev_ang_err: float | None = None
        self._prev_cmd = np.zeros(3)
        self._mode = ""
        self._spot: np.ndarray | None = None  # the end spot chosen near the target's route end
        self._end_hold = False  # the robot held at its end spot last step
        self._end_pursue = False  # the robot pursued last step where the pixels count (the keep bound applies)
        self._stuck = 0  # steps in a row the robot commanded forward motion and did not move
        self._unstick = 0  # steps left of backing out of a wall contact
        self._known: np.ndarray | None = None  # (rows, cols) bool: the occupied cells the planner knows ("seen")
        self._shown: list[np.ndarray] = []  # (rows, cols) bool per frame: the cells shown, the last seen_s of frames
        self._known_rev = 0  # changes whenever _known does (the inflated grid's cache key)
        self._seen: tuple[np.ndarray, np.ndarray] | None = None  # the target's (position, velocity) last in the frame
        self._unseen_steps = 0  # steps since then
        self.last_info: dict = {}

    def _static(self, state) -> np.ndarray:
        """The inflated static grid the planner knows (``known_map``), cached while it does not change."""
        key = (id(state.grid.occupied), self._known_rev)
        if key != self._static_key:
            r = (state.robot_radius + self.config.inflation_margin) / state.grid.resolution
            known = state.grid.occupied if self._known is None else self._known
            self._static_blocked = geo.inflate(known, r)
            self._static_key = key
        return self._static_blocked

    def reveal(self, state) -> None:
        """With ``known_map`` "seen": the occupied cells the camera shows now (within ``view_range`` and the field of
        view, no opaque cell on the ray before them) join the known map, which holds those of the last ``seen_s``."""
        c, grid = self.config, state.grid
        if c.known_map != "seen":
            return
        p = np.asarray(state.robot.position, dtype=np.float64)
        cells = np.argwhere(grid.occupied)  # (M, 2) row, col
        centres = grid.cell_to_world(cells)  # (M, 2)
        d = np.hypot(*(centres - p).T)  # (M,)
        bearing = wrap_angle(np.arctan2(centres[:, 1] - p[1], centres[:, 0] - p[0]) - float(state.robot.yaw))  # (M,)
        near = np.flatnonzero((d <= c.view_range) & (np.abs(bearing) <= math.radians(c.view_fov_deg) / 2))  # (K,)
        samples = int(np.ceil(c.view_range / (0.5 * grid.resolution))) + 1
        t = np.linspace(0.0, 1.0, samples)  # (S,)
        rays = p[None, None] + t[None, :, None] * (centres[near] - p)[:, None]  # (K, S, 2)
        rc = grid.world_to_cell(rays)  # (K, S, 2)
        rc = np.clip(rc, 0, np.array(grid.occupied.shape) - 1)
        opaque = grid.sight_blocked[rc[..., 0], rc[..., 1]]  # (K, S)
        before = t[None] * d[near, None] < d[near, None] - 0.75 * grid.resolution  # (K, S): short of the cell itself
        visible = near[~(opaque & before).any(1)]
        shown = np.zeros_like(grid.occupied)
        shown[cells[visible, 0], cells[visible, 1]] = True
        if c.seen_s < 0:  # the whole episode: one running union
            known = shown if self._known is None else self._known | shown
        else:
            self._shown = [*self._shown, shown][-(int(round(c.seen_s / state.dt)) + 1) :]
            known = np.logical_or.reduce(self._shown)
        if self._known is None or not np.array_equal(known, self._known):
            self._known, self._known_rev = known, self._known_rev + 1

    def _blocked(self, state) -> np.ndarray:
        """The planning grid: inflated static obstacles and the distractors as discs (kept clear of, not walls)."""
        c = self.config
        others = [h for h in state.humans if not h.is_target]
        centres = [h.position for h in others]
        radii = [h.radius + state.robot_radius + c.human_clearance for h in others]
        return block_discs(self._static(state), state.grid, centres, radii)

    @staticmethod
    def _leave_margin(blocked: np.ndarray, start: tuple[int, int], walls: np.ndarray) -> tuple[int, int]:
        """The planning start: the robot's cell, or, when it stands in an inflated margin, the nearest free cell it
        can reach without crossing a wall cell of ``walls`` (any nearest free cell when none is reached)."""
        if not blocked[start]:
            return start
        near = geo.nearest_reachable_free(blocked, ~walls, start)
        if near is None:
            near = geo.nearest_free_cell(blocked, start)
        return start if near is None else near

    def _tight(self, state) -> np.ndarray:
        """The static grid inflated by the robot radius plus ``straight_margin`` only (for straight drives)."""
        key = id(state.grid.occupied)
        if key != self._tight_key:
            r = (state.robot_radius + self.config.straight_margin) / state.grid.resolution
            self._tight_blocked = geo.inflate(state.grid.occupied, r)
            self._tight_key = key
        return self._tight_blocked

    def _straight_free(self, state, a: np.ndarray, b: np.ndarray, stop_short: float = 0.0) -> bool:
        """Whether the robot could drive straight from ``a`` towards ``b``, up to ``stop_short`` metres before it: no
        cell of ``_tight`` on the way (the robot's own cell, in a margin, is ignored)."""
        blocked, grid = self._tight(state), state.grid
        d = float(np.hypot(*(b - a)))
        end = a + (b - a) * max(d - stop_short, 0.0) / max(d, 1e-9)
        n = max(2, int(np.ceil(np.hypot(*(end - a)) / (0.5 * grid.resolution))) + 1)
        pts = a[None] + np.linspace(0.0, 1.0, n)[:, None] * (end - a)[None]  # (n, 2)
        rc = grid.world_to_cell(pts)
        if not grid.in_bounds(rc).all():
            return False
        hit = blocked[rc[:, 0], rc[:, 1]]  # (n,)
        if hit[np.hypot(*(pts - a).T) > grid.resolution].any():  # the robot's own cell may lie in the margin
            return False
        others = [h for h in state.humans if not h.is_target]
        if not others:
            return True
        centres = np.array([h.position for h in others], dtype=np.float64)  # (P, 2)
        radii = np.array([h.radius for h in others]) + state.robot_radius + self.config.straight_margin  # (P,)
        here = np.hypot(*(centres - a).T) >= radii  # a person already touching the robot does not block its way out
        return not bool(((geo.segment_point_distance(a, end, centres) < radii) & here).any())

    def _escape(self, state, p: np.ndarray, u_away: np.ndarray) -> np.ndarray:
        """The unit world direction (2,) to back away along: ``u_away`` turned by the first of ``escape_turns`` with
        ``escape_probe`` of free straight drive; ``u_away`` when none is free."""
        c = self.config
        for turn in c.escape_turns:
            cs, sn = math.cos(turn), math.sin(turn)
            d = np.array([cs * u_away[0] - sn * u_away[1], sn * u_away[0] + cs * u_away[1]])
            if self._straight_free(state, p, p + c.escape_probe * d):
                return d
        return u_away

    def _sidestep(self, state, p: np.ndarray, tgt: np.ndarray) -> np.ndarray | None:
        """The unit world direction (2,) across the line of sight that leads away from the nearest other person
        on it (within its radius plus ``sidestep_clearance``, between the robot and the target), where the walls
        leave the line clear and ``escape_probe`` of straight drive that way is free; None otherwise."""
        c = self.config
        others = [h for h in state.humans if not h.is_target]
        if not others or not self._view_clear(state, p, tgt):
            return None
        centres = np.array([h.position for h in others], dtype=np.float64)  # (P, 2)
        radii = np.array([h.radius for h in others]) + c.sidestep_clearance  # (P,)
        line = tgt - p
        n = float(np.hypot(*line))
        along = (centres - p) @ line / max(n * n, 1e-9)  # (P,) fraction of the way to the target
        gap = geo.segment_point_distance(p, tgt, centres)  # (P,)
        on = (gap < radii) & (along > 0) & (along < 1)
        if not on.any():
            return None
        j = int(np.flatnonzero(on)[np.argmin(gap[on])])
        across = np.array([-line[1], line[0]]) / max(n, 1e-9)  # (2,) unit, left of the line
        side = -across if float((centres[j] - p) @ across) > 0 else across
        return side if self._straight_free(state, p, p + c.escape_probe * side) else None

    def _view(self, state, whole: bool = False) -> np.ndarray:
        """The grid's opaque cells (``whole``: every occupied cell, low furniture too) inflated by ``view_margin``
        (for sight tests), cached per episode."""
        key = (id(state.grid.occupied), whole)
        if key not in self._view_blocked:
            cells = state.grid.occupied if whole else state.grid.sight_blocked
            self._view_blocked[key] = geo.inflate(cells, self.config.view_margin / state.grid.resolution)
        return self._view_blocked[key]

    def _view_clear(self, state, a: np.ndarray, b: np.ndarray, whole: bool = False) -> bool:
        """Whether the segment ``a`` -> ``b`` crosses no cell of ``_view`` (the cells within ``view_margin`` of ``a``
        and ``b`` are ignored: the robot or the person may stand in the thickened margin)."""
        grid, blocked = state.grid, self._view(state, whole)
        d = float(np.hypot(*(b - a)))
        n = max(2, int(np.ceil(d / (0.5 * grid.resolution))) + 1)
        t = np.linspace(0.0, 1.0, n)
        pts = a[None] + t[:, None] * (b - a)[None]  # (n, 2)
        rc = grid.world_to_cell(pts)
        if not grid.in_bounds(rc).all():
            return False
        keep = (t * d > self.config.view_margin + grid.resolution) & ((1 - t) * d > self.config.view_margin)
        return not bool(blocked[rc[keep, 0], rc[keep, 1]].any())

    def _sees(
        self, state, xy: np.ndarray, point: np.ndarray | None = None, halfwidth: float = 0.0, whole: bool = False
    ) -> bool:
        """Whether ``point`` (the target by default) is in view from ``xy``: no opaque cell (``whole``: no occupied
        cell, so that low furniture hides no leg either) and no other person on the line of sight; with
        ``halfwidth``, also on the lines to the points that far to either side of it."""
        tgt = np.asarray(state.target.position if point is None else point, dtype=np.float64)
        ends = [tgt]
        if halfwidth > 0:
            d = tgt - xy
            side = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9) * halfwidth  # (2,) across the view
            ends += [tgt + side, tgt - side]
        if not all(self._view_clear(state, xy, e, whole) for e in ends):
            return False
        others = [h for h in state.humans if not h.is_target]
        if not others:
            return True
        centres = np.array([h.position for h in others], dtype=np.float64)  # (P, 2)
        radii = np.array([h.radius for h in others]) + self.config.view_clearance  # (P,)
        return not any(bool((geo.segment_point_distance(xy, e, centres) < radii).any()) for e in ends)

    def target_shown(self, state) -> float:
        """The target's visible pixels in the last frame (ground-truth detections) over the metric's facing bound."""
        det = state.detections
        i = det.target_index
        if i is None:
            return 0.0
        lo, _ = visible_px_bounds(int(det.image_wh[0]), int(det.image_wh[1]))
        return float(det.visible_px[i]) / max(lo, 1.0)

    def _good_end_spot(
        self, state, xy: np.ndarray, end: np.ndarray, route: np.ndarray, lo: float, hi: float, halfwidth=None
    ) -> bool:
        """Whether the robot at ``xy`` would see the target at its route ``end``, ``lo``-``hi`` m from it, out of the
        way of the ``route`` still to walk."""
        c = self.config
        d = float(np.hypot(*(end - xy)))
        if not lo <= d <= hi:
            return False
        if len(route) > 1:
            near = min(float(geo.segment_point_distance(a, b, xy[None])[0]) for a, b in zip(route[:-1], route[1:]))
            if near < c.end_route_clearance:
                return False
        hw = c.end_view_halfwidth if halfwidth is None else halfwidth
        return self._sees(state, xy, end, hw, whole=c.end_spot_whole)

    def in_end_phase(self, state) -> bool:
        """Whether the target has finished its route or has at most ``end_range`` of it left (never when < 0)."""
        c, tgt = self.config, state.target
        if c.end_range < 0:
            return False
        return tgt.status == "finished" or path_length(np.asarray(tgt.remaining_route).reshape(-1, 2)) <= c.end_range

    def arrived(self, state) -> bool:
        """Whether the target has finished its route or stands within ``end_shown_m`` of its end point."""
        tgt = state.target
        route = np.asarray(tgt.remaining_route, dtype=np.float64).reshape(-1, 2)
        end = route[-1] if len(route) else tgt.position
        return tgt.status == "finished" or float(np.hypot(*(tgt.position - end))) <= self.config.end_shown_m

    def end_spot(self, state) -> np.ndarray | None:
        """Where to wait for the target at its route end: None while more than ``end_range`` of route is left; the
        robot's own position when it is a good spot; else the cheapest free spot on the rings round the end point
        that sees it (the previous choice kept unless another is ``end_switch`` cheaper); None when none does."""
        c, tgt = self.config, state.target
        route = np.asarray(tgt.remaining_route, dtype=np.float64).reshape(-1, 2)
        if not self.in_end_phase(state):
            self._spot = None
            return None
        end = route[-1]
        p = np.asarray(state.robot.position, dtype=np.float64)
        slack = c.end_keep_slack if self._end_hold else 0.0
        # Sight by the grid alone holds the robot only while the target is still on its way: once it stands at its
        # end, the camera must show it (the hold on the pixels, in ``act``).
        if not (self.arrived(state) and self.target_shown(state) < 1.0):
            # Where it stands is a good spot: within the band (with slack, and sight of the end point's centre only,
            # when already holding there).
            halfwidth = 0.0 if self._end_hold else None
            if self._good_end_spot(state, p, end, route, c.end_min - slack, c.end_max + slack, halfwidth):
                return p
        blocked, grid = self._static(state), state.grid

        def cost(xy: np.ndarray) -> float:  # m to the spot, plus a penalty when the robot cannot see it
            return float(np.hypot(*(xy - p))) + (0.0 if line_of_sight(p, xy, grid) else c.end_hidden_cost)

        ang = np.arange(c.end_angles) * (2 * np.pi / c.end_angles)  # (A,)
        ring = np.array([[np.cos(a), np.sin(a)] for a in ang])  # (A, 2)
        cands = np.concatenate([end[None] + r * ring for r in c.end_radii])  # (R*A, 2)
        rc = grid.world_to_cell(cands)
        inside = grid.in_bounds(rc)
        free = np.zeros(len(cands), bool)
        free[inside] = ~blocked[rc[inside, 0], rc[inside, 1]]
        best, best_cost = None, np.inf
        for xy in cands[free]:
            if not self._good_end_spot(state, xy, end, route, 0.0, np.inf):
                continue
            if (xy_cost := cost(xy)) < best_cost:
                best, best_cost = xy, xy_cost
        if self._spot is not None and self._good_end_spot(state, self._spot, end, route, 0.0, np.inf):
            if cost(self._spot) <= best_cost + c.end_switch:
                return self._spot
        self._spot = best
        return best

    def view_index(self, state, path: np.ndarray) -> int:
        """The goal on a path that ends at the target: walking back from the target, the first point at least
        ``follow_distance`` from it (straight) that sees it past walls and people; the point ``follow_distance`` of
        path before the end when none does."""
        c, tgt = self.config, np.asarray(state.target.position, dtype=np.float64)
        far = np.hypot(path[:, 0] - tgt[0], path[:, 1] - tgt[1]) >= c.follow_distance
        for i in np.flatnonzero(far)[::-1][: c.view_tries]:
            if self._sees(state, path[i]):
                return int(i)
        return geo.point_at_distance_from_end(path, c.follow_distance)

    def remembered(self, state) -> np.ndarray | None:
        """Where the target was last seen in the frame, moved on along its velocity then, while ``memory_s`` after it
        left the frame has not passed (for ever with ``memory_s < 0``); None when the frame shows it, memory is off,
        or it has run out. Call once per step (it counts the unseen steps)."""
        c, tgt = self.config, state.target
        if state.detections.target_index is not None:
            self._seen = (np.asarray(tgt.position, dtype=np.float64), np.asarray(tgt.velocity, dtype=np.float64))
            self._unseen_steps = 0
            return None
        self._unseen_steps += 1
        elapsed = self._unseen_steps * state.dt
        forever = c.memory_s < 0
        if c.memory_s == 0 or self._seen is None or (elapsed > c.memory_s and not forever):
            return None
        position, velocity = self._seen
        point = position + velocity * c.memory_velocity * elapsed
        near = float(np.hypot(*(point - np.asarray(state.robot.position)))) <= c.follow_distance + c.goal_tolerance
        if near and not forever:
            self._seen = None  # there, and no sight: the memory is spent until the next sighting
            return None
        return point

    def plan_to_target(self, state) -> np.ndarray:
        """A densified world path ``(M, 2)`` from the robot to the target over the inflated static grid (people do
        not block the robot, but it keeps clear of them), ending exactly on the target; the straight line when A*
        finds none."""
        return self.plan_to(state, np.asarray(state.target.position, dtype=np.float64))

    def plan_to(self, state, goal_xy: np.ndarray) -> np.ndarray:
        """A densified world path ``(M, 2)`` from the robot to ``goal_xy``, as ``plan_to_target``."""
        c, grid = self.config, state.grid
        tgt = np.asarray(goal_xy, dtype=np.float64)
        if c.known_map == "none":
            return geo.densify(np.stack([np.asarray(state.robot.position, dtype=np.float64), tgt]), c.path_spacing)
        found: list[np.ndarray] = []
        # The distractors kept clear of, and the static grid alone (people do not block the robot): the first unless
        # the distractors close every way (a door) or make it more than people_detour longer.
        for blocked in (self._blocked(state), self._static(state)):
            rows, cols = blocked.shape
            start = tuple(int(v) for v in grid.world_to_cell(state.robot.position))
            start = (min(max(start[0], 0), rows - 1), min(max(start[1], 0), cols - 1))
            if blocked[start]:  # in a margin: the path leaves from where the robot stands, through the margin round it
                near = block_discs(np.zeros_like(blocked), grid, [state.robot.position], [c.margin_exit])
                blocked = blocked & ~(near & ~self._tight(state))
            start = self._leave_margin(blocked, start, grid.occupied)
            end = geo.nearest_free_cell(blocked, tuple(int(v) for v in grid.world_to_cell(tgt)))
            if end is None or not geo.connected(blocked, start, end):  # A* would search the whole grid in vain
                continue
            cells = geo.astar(blocked, start, end, c.max_expansions)
            if cells is not None and len(cells) >= 2:
                pts = grid.cell_to_world(cells)
                pts[0], pts[-1] = state.robot.position, tgt
                found.append(pts)
                if c.people_detour < 0:
                    break
        if not found:
            return geo.densify(np.stack([state.robot.position, tgt]), c.path_spacing)
        pts = found[0]
        if len(found) == 2 and path_length(found[0]) > path_length(found[1]) + c.people_detour:
            pts = found[1]
        return geo.densify(pts, c.path_spacing)

    def _chase_point(self, path: np.ndarray, i0: int, p: np.ndarray):
        """The point of ``path`` (M, 2) to steer at from ``p`` (2,) nearest path index ``i0``: the lookahead point, or
        the corner first on a sharp bend; returns (chase (2,), to_chase (2,), its length, its unit vector (2,))."""
        c = self.config
        i_look = min(geo.lookahead_index(path, i0, c.lookahead), len(path) - 1)
        i_chase = geo.turn_index(path, i0, i_look, c.max_turn)
        if i_chase <= i0:
            i_chase = min(i0 + 1, len(path) - 1)
        near = np.hypot(*(path[i_chase:] - p).T) < c.chase_min  # (M - i_chase,)
        if near[0] and not near.all():
            i_chase += int(np.argmin(near))  # the first point beyond chase_min
        chase = path[i_chase]
        to_chase = chase - p
        n_chase = float(np.hypot(*to_chase))
        u_chase = to_chase / n_chase if n_chase > 1e-6 else np.zeros(2)
        return chase, to_chase, n_chase, u_chase

    def _follow_path(self, state, path: np.ndarray, p: np.ndarray):
        """Chasing a fixed goal at the end of ``path`` (M, 2): the world velocity (2,) at the lookahead point (the
        corner first on a sharp bend), PD on the path length left; returns (v_world, chase, remaining, to_chase,
        n_chase)."""
        c = self.config
        i0 = geo.closest_index(path, p)
        remaining = path_length(path[i0:]) + float(np.hypot(*(path[i0] - p)))
        chase, to_chase, n_chase, u_chase = self._chase_point(path, i0, p)
        speed = float(
            geo.pd_command(np.array([remaining]), self._maybe(self._prev_lin_err), c.kp_lin, c.kd_lin, state.dt)[0]
        )
        self._prev_lin_err = remaining
        return u_chase * max(speed, 0.0), chase, remaining, to_chase, n_chase

    def act(self, state) -> np.ndarray:
        """The body-frame velocity command ``(3,)`` float32 [vx, vy, wz] for this state (vy = 0 unless holonomic)."""
        c = self.config
        robot, tgt, lim, dt = state.robot, state.target, state.limits, state.dt
        p = np.asarray(robot.position, dtype=np.float64)
        yaw = float(robot.yaw)
        tgt_xy = np.asarray(tgt.position, dtype=np.float64)
        to_target = tgt_xy - p
        dist = float(np.hypot(*to_target))
        tgt_vel = np.asarray(tgt.velocity, dtype=np.float64)
        u_away = -to_target / max(dist, 1e-6)  # unit, target -> robot
        closing = max(0.0, float(tgt_vel @ u_away))  # m/s the target walks at the robot (u_away: target -> robot)

        # Where the target will be: its remaining route at its top speed (the oracle may read it), and how close it
        # comes to where the robot stands now within the safety horizon.
        future = predict_positions(tgt, c.predict_s, dt)  # (M, 2), now first
        k = max(1, int(round(c.safety_s / dt)))
        closest = float(np.hypot(*(future[: k + 1] - p).T).min())
        face_target = math.atan2(to_target[1], to_target[0])
        end_phase = self.in_end_phase(state)
        can_strafe = float(lim.max_velocity[1]) > 1e-6
        holonomic = (c.holonomic or (c.end_holonomic and end_phase)) and can_strafe
        slack = c.end_keep_slack if self._end_hold else 0.0
        shown = self.target_shown(state)
        self.reveal(state)
        recall = self.remembered(state)  # (2,) or None: the out-of-sight path's goal from the last sighting
        # a robot pursuing on the pixels pursues on at fewer, until the target has arrived (then it must be shown)
        keep = self._end_pursue and not (c.arrived_no_keep and self.arrived(state))
        pursue_px = c.end_pursue_keep_px if keep else c.end_pursue_px
        follow = c.follow_distance
        if end_phase:
            follow = c.end_follow
            if 0 < shown < c.end_follow_px:
                follow = float(np.clip(dist * math.sqrt(shown / c.end_follow_px), c.follow_distance, c.end_follow))
        px_sight = end_phase or c.pursue_px_anywhere  # the pixels count as sight for the pursuit here
        shown_ok = px_sight and c.end_pursue_px >= 0 and shown >= pursue_px
        shown_near = end_phase and shown_ok
        pursuit_ok = (
            dist <= c.pursuit_range
            and (
                (shown_near and dist <= follow + c.end_pursue_near)
                or self._straight_free(state, p, tgt_xy, c.follow_distance)
            )
            and (self._sees(state, p) or shown_ok)
        )
        spot = None
        need_px = c.end_release_px if self._end_hold else c.end_keep_px
        far = c.end_keep_max if self._end_hold else c.end_max
        route_left = np.asarray(tgt.remaining_route, dtype=np.float64).reshape(-1, 2)  # (N, 2)
        route_end = route_left[-1] if len(route_left) else tgt_xy
        to_end = float(np.hypot(*(route_end - p)))
        end_clear = to_end >= c.end_near_min - slack and (c.end_hold_reach < 0 or to_end <= c.end_hold_reach + slack)
        if end_phase and shown >= need_px and c.end_min - slack <= dist <= far and end_clear:
            spot = p  # the camera shows the target within the band near its route end: stay there
        elif end_phase and not pursuit_ok:
            spot = self.end_spot(state)
        self._end_hold = False
        if spot is not None and float(np.hypot(*(spot - p))) <= c.goal_tolerance:
            # At a spot that sees the route end: stand, facing the target.
            mode, goal, chase, remaining = "end_hold", p, tgt_xy, 0.0
            self._end_hold = True
            v_world, to_chase, n_chase = np.zeros(2), to_target, dist
            self._prev_lin_err = None
        elif spot is not None:
            mode, goal = "end_go", spot
            v_world, chase, remaining, to_chase, n_chase = self._follow_path(state, self.plan_to(state, spot), p)
        elif pursuit_ok:
            # In view and nothing in the way: face the target and hold the distance along the line (a differential
            # robot then trails the target's own way round corners, camera on it).
            mode = "pursue"
            goal, chase, remaining = tgt_xy + follow * u_away, tgt_xy, dist - follow
            radial = -float(tgt_vel @ u_away) * c.feedforward  # the target's speed away from the robot (signed)
            speed = float(
                geo.pd_command(np.array([remaining]), self._maybe(self._prev_lin_err), c.kp_lin, c.kd_lin, dt)[0]
            )
            self._prev_lin_err = remaining
            v_world = -u_away * (speed + radial)
            to_chase, n_chase = to_target, dist
        else:
            # Out of straight reach: the shortest path to the target (the reference's geodesic), its last
            # follow_distance cut off, chased at a lookahead point (the corner first on a sharp bend).
            if recall is None:
                path = self.plan_to_target(state)
                i_goal = self.view_index(state, path)
            else:  # the remembered point, its last follow_distance of path cut off
                path = self.plan_to(state, recall)
                i_goal = geo.point_at_distance_from_end(path, c.follow_distance)
            goal = path[i_goal]
            i0 = geo.closest_index(path[: i_goal + 1], p)
            remaining = path_length(path[i0 : i_goal + 1]) + float(np.hypot(*(path[i0] - p)))
            chase, to_chase, n_chase, u_chase = self._chase_point(path, i0, p)
            if remaining <= c.goal_tolerance:
                mode = "hold"
                v_world = np.zeros(2)
                self._prev_lin_err = None
            else:
                mode = "path"
                speed = float(
                    geo.pd_command(np.array([remaining]), self._maybe(self._prev_lin_err), c.kp_lin, c.kd_lin, dt)[0]
                )
                self._prev_lin_err = remaining
                ff = tgt_vel * c.feedforward
                v_world = u_chase * max(speed, 0.0) + (ff if float(u_chase @ ff) > 0 else 0.0)
        below = shown < (c.sidestep_until_px if self._mode == "sidestep" else 1.0)
        side = self._sidestep(state, p, tgt_xy) if end_phase and holonomic and below else None
        if side is not None:  # a person hides the target near its route end: step aside, facing it
            mode = "sidestep"
            v_world = v_world - float(v_world @ side) * side + c.sidestep_speed * side
        self._mode = mode
        self._end_pursue = px_sight and mode == "pursue"
        # Never faster towards the target than the robot can stop from before stop_distance (braking at stop_decel),
        # plus the target's own speed away: a path that passes the target is driven, not rammed.
        u_to = -u_away
        away_speed = max(0.0, float(tgt_vel @ u_to))
        cap = math.sqrt(2.0 * c.stop_decel * max(dist - c.stop_distance, 0.0)) + away_speed
        v_to = float(v_world @ u_to)
        if v_to > cap:
            v_world = v_world - (v_to - cap) * u_to
        v_to_target = float(v_world @ u_to)
        # backing up: the target is (or within the safety horizon will be) closer than backup_distance; a target
        # predicted close but not walking at a robot beyond backup_hold_within does not stop it approaching
        back = closing + c.backup_gain * max(c.follow_distance - dist, 0.0)  # m/s away from the target
        backup = min(dist, closest) < c.backup_distance and (back > 0 or dist <= c.backup_hold_within)
        if backup:
            mode = "backup"
            strafe = c.backup_holonomic and can_strafe
            away = self._escape(state, p, u_away) if strafe else u_away
            v_away = float(v_world @ away)
            if v_away < back:
                v_world = v_world + (back - v_away) * away
            v_to = float(v_world @ u_to)
            if v_to > 0:  # on a turned escape direction the rest of the wanted velocity may close in: not now
                v_world = v_world - v_to * u_to
            self._prev_lin_err = None
            holonomic = holonomic or strafe

        # A wall slid along (measured forward speed below the last command): the next commands start from the
        # measured velocity, and the robot turns before it drives forward again.
        slipped = float(robot.velocity[0]) < float(self._prev_cmd[0]) - c.block_slip and self._prev_cmd[0] > 0
        moving = abs(float(robot.velocity[0])) > 0.05 or abs(float(robot.velocity[1])) > 0.05
        pushed = float(self._prev_cmd[0]) > 0.2 and not moving  # forward commanded, no motion measured
        if slipped:
            self._prev_cmd = np.array([float(robot.velocity[0]), 0.0, float(self._prev_cmd[2])])

        # The heading: along the path while travelling forward to a goal ahead; facing the target (the camera must
        # keep it in view) when holding, backing up, or when the goal lies behind the robot (it reverses there).
        body = geo.world_to_body(v_world, yaw)
        reverse = body[0] < 0 and (backup or n_chase < c.reverse_within)
        travelling = mode in ("path", "end_go") and not reverse and not holonomic
        desired_yaw = math.atan2(to_chase[1], to_chase[0]) if travelling and n_chase > 1e-6 else face_target
        if travelling and line_of_sight(p, tgt_xy, state.grid):  # keep the camera on the target where it can
            leaning = desired_yaw + float(np.clip(wrap_angle(face_target - desired_yaw), -c.view_bias, c.view_bias))
            ahead = p + c.bias_clear * np.array([math.cos(leaning), math.sin(leaning)])
            if c.bias_clear <= 0 or self._straight_free(state, p, ahead):
                desired_yaw = leaning
        ang_err = wrap_angle(desired_yaw - yaw)
        wz = float(geo.pd_command(np.array([ang_err]), self._maybe(self._prev_ang_err), c.kp_ang, c.kd_ang, dt)[0])
        self._prev_ang_err = ang_err
        if holonomic:
            v = body
        else:  # differential: only the part of the wanted velocity along the heading, signed (negative: reverse)
            fwd = float(body[0])
            if travelling and abs(ang_err) > c.heading_stop:
                fwd = 0.0
            if slipped and abs(ang_err) > c.blocked_heading:
                fwd = min(fwd, 0.0)
            if c.backup_no_approach and backup and fwd * float(np.array([math.cos(yaw), math.sin(yaw)]) @ u_to) > 0:
                fwd = 0.0
            v = np.array([fwd, 0.0])

        # Wall contact: forward commanded, no motion measured. Back out for a few steps (a replan follows).
        self._stuck = self._stuck + 1 if pushed else 0
        if self._stuck >= c.stuck_steps:
            self._unstick, self._stuck = c.unstick_steps, 0
        if self._unstick > 0:
            self._unstick -= 1
            mode = "unstick"
            v = np.array([-0.5, 0.0])
        desired = np.array([v[0], v[1], wz])
        high = np.asarray(lim.max_velocity, dtype=np.float64)
        low = np.array([float(lim.min_vx), -high[1], -high[2]])
        # A saturated translation keeps its direction: scale both axes, not each alone.
        lin = desired[:2]
        scale = 1.0
        for j in range(2):
            bound = high[j] if lin[j] >= 0 else -low[j]
            if abs(lin[j]) > bound > 0:
                scale = min(scale, bound / abs(lin[j]))
        desired[:2] = lin * scale
        cmd = geo.smooth_command(
            self._prev_cmd, desired, np.asarray(lim.max_acceleration) * c.accel_scale, dt, low, high
        )
        self._prev_cmd = cmd
        self.last_info = {
            "mode": mode,
            "distance": dist,
            "remaining": remaining,
            "goal": goal,
            "chase": chase,
            "closest_ahead": closest,
            "v_to_target": v_to_target,  # m/s of the wanted world velocity towards the target, before backing up
            "forward": float(desired[0]),  # m/s: the wanted body-frame forward speed, before the smoothing
            "lateral": float(desired[1]),  # m/s: the wanted body-frame sideways speed (0 unless holonomic now)
        }
        return cmd.astype(np.float32)

    def observe_executed(self, command: np.ndarray) -> None:
        """Another driver executed ``command`` (3,) instead of this step's label (DAgger, executed-command noise):
        the next command is smoothed from it, and the wall-slide test compares the measured velocity with it, not
        with a label the robot never received (which made the labels of such states flip between full and zero
        forward speed)."""
        self._prev_cmd = np.asarray(command, dtype=np.float64).reshape(3).copy()

    @staticmethod
    def _maybe(value: float | None) -> np.ndarray | None:
        return None if value is None else np.array([value])
