"""Pure geometry for the oracle expert: grid inflation, A*, path densification, lookahead, turn points, PD, smoothing.

Every function is stateless and numpy-only (angles wrap with the simulator's ``wrap_angle``), so each can be tested
alone. Grid cells are ``(row, col)`` integer pairs;
world points are ``(x, y)`` metres; paths are ``(N, 2)`` arrays.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from scipy import ndimage

from lerobot_refertrack.sim.scene import wrap_angle

SQRT2 = math.sqrt(2.0)
NEIGHBOURS = (
    (-1, 0, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (-1, -1, SQRT2),
    (-1, 1, SQRT2),
    (1, -1, SQRT2),
    (1, 1, SQRT2),
)


def inflate(occupied: np.ndarray, radius_cells: float) -> np.ndarray:
    """Occupied ``(rows, cols)`` bool grid grown by a disc of ``radius_cells``: the free space of a round robot."""
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied must be a 2-D grid, got shape {occ.shape}")
    r = int(math.ceil(radius_cells))
    if r <= 0:
        return occ.copy()
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = (xx**2 + yy**2) <= radius_cells**2
    return ndimage.binary_dilation(occ, structure=disc, border_value=1)


def nearest_free_cell(blocked: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    """The free cell nearest to ``cell`` (itself when free), clamped onto the grid; None when nothing is free."""
    rows, cols = blocked.shape
    r, c = min(max(int(cell[0]), 0), rows - 1), min(max(int(cell[1]), 0), cols - 1)
    if not blocked[r, c]:
        return r, c
    free = np.argwhere(~blocked)  # (F, 2)
    if not len(free):
        return None
    i = int(np.argmin((free[:, 0] - r) ** 2 + (free[:, 1] - c) ** 2))
    return int(free[i, 0]), int(free[i, 1])


def connected(blocked: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether free cells ``a`` and ``b`` of ``blocked`` are joined by free cells (8-connected, as A* moves)."""
    if blocked[a] or blocked[b]:
        return False
    labels, _ = ndimage.label(~blocked, structure=np.ones((3, 3), bool))
    return bool(labels[a] == labels[b])


def nearest_reachable_free(
    blocked: np.ndarray, passable: np.ndarray, cell: tuple[int, int], max_cells: int = 2_000
) -> tuple[int, int] | None:
    """The free cell of ``blocked`` nearest to ``cell`` by a 4-connected walk through ``passable`` cells (so never
    across a wall), visiting at most ``max_cells``; None when none is reached."""
    rows, cols = blocked.shape
    start = (min(max(int(cell[0]), 0), rows - 1), min(max(int(cell[1]), 0), cols - 1))
    seen = {start}
    frontier = [start]
    while frontier and len(seen) <= max_cells:
        nxt = []
        for r, c in frontier:
            if not blocked[r, c]:
                return r, c
            for dr, dc, _ in NEIGHBOURS[:4]:
                q = (r + dr, c + dc)
                if 0 <= q[0] < rows and 0 <= q[1] < cols and q not in seen and passable[q]:
                    seen.add(q)
                    nxt.append(q)
        frontier = nxt
    return None


def astar(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int], max_expansions: int = 200_000):
    """Shortest 8-connected path on a bool grid (``True`` = blocked), no corner cutting, octile heuristic.

    Returns an ``(N, 2)`` int array of (row, col) from start to goal inclusive, or None when the goal is unreachable
    (or ``max_expansions`` is exceeded). The start cell may be blocked (the robot may graze an inflated wall).
    """
    rows, cols = blocked.shape
    s, g = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
    for name, p in (("start", s), ("goal", g)):
        if not (0 <= p[0] < rows and 0 <= p[1] < cols):
            raise ValueError(f"{name} cell {p} is outside the {rows}x{cols} grid")
    if blocked[g]:
        return None
    if s == g:
        return np.array([s])

    def h(p: tuple[int, int]) -> float:
        dr, dc = abs(p[0] - g[0]), abs(p[1] - g[1])
        return (dr + dc) + (SQRT2 - 2.0) * min(dr, dc)

    g_cost = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(s), 0.0, s)]
    closed: set[tuple[int, int]] = set()
    while heap and len(closed) < max_expansions:
        _, cost, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == g:
            path = [cur]
            while cur in parent:
                cur = parent[cur]
                path.append(cur)
            return np.array(path[::-1])
        closed.add(cur)
        for dr, dc, step in NEIGHBOURS:
            nr, nc = cur[0] + dr, cur[1] + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or blocked[nr, nc]:
                continue
            if dr and dc and (blocked[cur[0] + dr, cur[1]] or blocked[cur[0], cur[1] + dc]):
                continue  # no squeezing diagonally between two blocked cells
            nxt = (nr, nc)
            new = cost + step
            if new < g_cost.get(nxt, math.inf):
                g_cost[nxt] = new
                parent[nxt] = cur
                heapq.heappush(heap, (new + h(nxt), new, nxt))
    return None


def densify(path: np.ndarray, spacing: float) -> np.ndarray:
    """Resamples an ``(N, 2)`` polyline at equal arc-length ``spacing`` (both ends kept): ``(M, 2)``."""
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or not len(p):
        raise ValueError(f"path must have shape (N, 2) with N >= 1, got {p.shape}")
    seg = np.hypot(*np.diff(p, axis=0).T)  # (N-1,)
    keep = np.concatenate([[True], seg > 1e-12])
    p, seg = p[keep], seg[seg > 1e-12]
    if len(p) == 1:
        return p.copy()
    s = np.concatenate([[0.0], np.cumsum(seg)])  # (N,)
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)


def closest_index(path: np.ndarray, point: np.ndarray) -> int:
    """Index of the path vertex closest to ``point``."""
    d = np.hypot(path[:, 0] - point[0], path[:, 1] - point[1])
    return int(np.argmin(d))


def lookahead_index(path: np.ndarray, start_index: int, distance: float) -> int:
    """The first vertex at arc length >= ``distance`` after ``start_index`` (the last one when the path is shorter)."""
    seg = np.hypot(*np.diff(path[start_index:], axis=0).T)
    if not len(seg):
        return len(path) - 1
    s = np.cumsum(seg)
    hit = np.flatnonzero(s >= distance)
    return start_index + 1 + int(hit[0]) if hit.size else len(path) - 1


def turn_index(path: np.ndarray, start_index: int, end_index: int, max_turn: float) -> int:
    """On a large turn, the vertex where the heading between ``start_index`` and ``end_index`` first bends by more
    than ``max_turn`` radians from its initial direction (the corner to chase first); else ``end_index``."""
    if end_index - start_index < 2:
        return end_index
    d = np.diff(path[start_index : end_index + 1], axis=0)  # (n, 2)
    heading = np.arctan2(d[:, 1], d[:, 0])
    bend = np.abs(wrap_angle(heading - heading[0]))
    hit = np.flatnonzero(bend > max_turn)
    return start_index + int(hit[0]) if hit.size else end_index


def world_to_body(vec_xy: np.ndarray, yaw: float) -> np.ndarray:
    """A world-frame ``(2,)`` vector in the body frame of a robot with heading ``yaw`` (x forward, y left)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * vec_xy[0] + s * vec_xy[1], -s * vec_xy[0] + c * vec_xy[1]])


def pd_command(
    error: np.ndarray, prev_error: np.ndarray | None, kp: np.ndarray, kd: np.ndarray, dt: float
) -> np.ndarray:
    """A PD law per axis: ``kp * e + kd * de/dt`` (no derivative on the first step)."""
    e = np.asarray(error, dtype=np.float64)
    de = np.zeros_like(e) if prev_error is None else (e - np.asarray(prev_error, dtype=np.float64)) / dt
    return np.asarray(kp) * e + np.asarray(kd) * de


def smooth_command(
    prev: np.ndarray, desired: np.ndarray, max_accel: np.ndarray, dt: float, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """``desired`` clipped to [low, high], then moved from ``prev`` by at most ``max_accel * dt`` per axis."""
    target = np.clip(np.asarray(desired, dtype=np.float64), low, high)
    step = np.asarray(max_accel, dtype=np.float64) * dt
    return np.asarray(prev, dtype=np.float64) + np.clip(target - prev, -step, step)


def point_at_distance_from_end(path: np.ndarray, distance: float) -> int:
    """Index of the last vertex of ``path`` that is at least ``distance`` of arc length before its end (0 if none)."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    if not len(seg):
        return 0
    to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # (N,) arc length from each vertex to the end
    hit = np.flatnonzero(to_end >= distance)
    return int(hit[-1]) if hit.size else 0


def segment_point_distance(a_xy, b_xy, points: np.ndarray) -> np.ndarray:
    """Distance of each ``(P, 2)`` point to the segment from ``a_xy`` to ``b_xy``: ``(P,)``."""
    a, b = np.asarray(a_xy, dtype=np.float64), np.asarray(b_xy, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(p)) if denom < 1e-12 else np.clip((p - a) @ ab / denom, 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.hypot(*(p - closest).T)
