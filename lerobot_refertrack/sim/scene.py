"""Procedural indoor scenes: rooms split by walls with doors, corridors, furniture, and the occupancy grid.

Pure numpy (and scipy for the shortest paths). A scene is a list of axis-aligned boxes (walls and furniture) plus the
grid rasterised from them. ``plan_path`` gives grid shortest paths for the humans' routes (the expert may reuse it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from lerobot_refertrack.sim.state import OccupancyGrid


@dataclass(frozen=True)
class SceneConfig:
    min_width_m: float = 10.0  # floor plan width (x), lower bound
    max_width_m: float = 16.0  # floor plan width (x), upper bound
    min_depth_m: float = 8.0  # floor plan depth (y), lower bound
    max_depth_m: float = 12.0  # floor plan depth (y), upper bound
    min_room_m: float = 3.5  # rooms are not split below this side
    split_above_m: float = 6.0  # a region larger than this along an axis is split
    corridor_prob: float = 0.35  # chance that the first split is a corridor instead of a single wall
    corridor_width_m: tuple[float, float] = (1.8, 2.4)  # corridor width range
    door_width_m: float = 1.3  # door opening width
    wall_thickness_m: float = 0.12  # wall thickness
    wall_height_m: float = 2.5  # wall height
    furniture_per_room: tuple[int, int] = (1, 3)  # furniture pieces per room, inclusive range
    door_clearance_m: float = 1.0  # no furniture this close to a door centre
    resolution_m: float = 0.1  # occupancy grid cell size
    opaque_height_m: float = 1.0  # furniture at least this tall hides people in the grid's opaque layer (tables,
    # desks, sofas and crates are lower: the camera, 0.78 m up, sees a person's upper body over them)
    max_walls: int = 40  # wall boxes the MuJoCo model reserves
    max_furniture: int = 30  # furniture boxes the MuJoCo model reserves


# name, (sx, sy, sz) full size in metres, placed against a wall (True) or free-standing
FURNITURE_KINDS: tuple[tuple[str, tuple[float, float, float], bool], ...] = (
    ("table", (1.2, 0.7, 0.75), False),
    ("shelf", (0.4, 1.4, 1.8), True),
    ("sofa", (0.9, 1.9, 0.8), True),
    ("cabinet", (0.5, 0.9, 1.1), True),
    ("desk", (0.7, 1.3, 0.76), True),
    ("crate", (0.6, 0.6, 0.6), False),
)


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]  # world centre, metres
    half: tuple[float, float, float]  # half sizes, metres
    kind: str  # "wall" or a furniture kind


@dataclass(frozen=True)
class Scene:
    width: float  # metres along x, the floor spans [0, width]
    depth: float  # metres along y, the floor spans [0, depth]
    walls: tuple[Box, ...]
    furniture: tuple[Box, ...]
    rooms: tuple[tuple[float, float, float, float], ...]  # (x0, y0, x1, y1) per room
    doors: tuple[tuple[float, float], ...]  # door centres (x, y)
    grid: OccupancyGrid
    free_component: np.ndarray = field(repr=False)  # (rows, cols) bool: the largest connected free region


def _wall_segments(
    axis: int, at: float, lo: float, hi: float, doors: list[float], cfg: SceneConfig
) -> tuple[list[Box], list[tuple[float, float]]]:
    """Boxes of a wall at ``axis=at`` spanning [lo, hi] on the other axis, with openings at ``doors`` centres."""
    boxes, centres = [], []
    edges = [lo]
    for d in sorted(doors):
        edges += [d - cfg.door_width_m / 2, d + cfg.door_width_m / 2]
        centres.append((at, d) if axis == 0 else (d, at))
    edges.append(hi)
    t, h = cfg.wall_thickness_m / 2, cfg.wall_height_m / 2
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < 1e-3:
            continue
        mid, half = (a + b) / 2, (b - a) / 2
        if axis == 0:  # wall at x = at, along y
            boxes.append(Box((at, mid, h), (t, half, h), "wall"))
        else:
            boxes.append(Box((mid, at, h), (half, t, h), "wall"))
    return boxes, centres


def _door_positions(lo: float, hi: float, n: int, rng: np.random.Generator, cfg: SceneConfig) -> list[float]:
    margin = cfg.door_width_m / 2 + 0.3
    if hi - lo < 2 * margin:
        return [(lo + hi) / 2]
    if n == 1:
        return [float(rng.uniform(lo + margin, hi - margin))]
    # several doors: one per equal share of the wall
    edges = np.linspace(lo, hi, n + 1)
    return [
        float(rng.uniform(a + margin, b - margin)) if b - a > 2 * margin else (a + b) / 2
        for a, b in zip(edges, edges[1:])
    ]


def _split(
    region: tuple[float, float, float, float],
    rng: np.random.Generator,
    cfg: SceneConfig,
    walls: list[Box],
    doors: list[tuple[float, float]],
    rooms: list,
    first: bool,
) -> None:
    x0, y0, x1, y1 = region
    w, d = x1 - x0, y1 - y0
    if max(w, d) <= cfg.split_above_m or max(w, d) < 2 * cfg.min_room_m:
        rooms.append(region)
        return
    axis = 0 if w >= d else 1  # split across the longer side: axis 0 = a wall at constant x
    lo, hi = (x0, x1) if axis == 0 else (y0, y1)
    olo, ohi = (y0, y1) if axis == 0 else (x0, x1)
    if first and rng.random() < cfg.corridor_prob and hi - lo > 2 * cfg.min_room_m + cfg.corridor_width_m[1]:
        cw = float(rng.uniform(*cfg.corridor_width_m))
        c0 = float(rng.uniform(lo + cfg.min_room_m, hi - cfg.min_room_m - cw))
        c1 = c0 + cw
        for at in (c0, c1):
            n_doors = max(1, int((ohi - olo) // cfg.split_above_m))
            boxes, centres = _wall_segments(axis, at, olo, ohi, _door_positions(olo, ohi, n_doors + 1, rng, cfg), cfg)
            walls += boxes
            doors += centres
        corridor = (c0, y0, c1, y1) if axis == 0 else (x0, c0, x1, c1)
        rooms.append(corridor)
        parts = [(lo, c0), (c1, hi)]
    else:
        at = float(rng.uniform(lo + cfg.min_room_m, hi - cfg.min_room_m))
        boxes, centres = _wall_segments(axis, at, olo, ohi, _door_positions(olo, ohi, 1, rng, cfg), cfg)
        walls += boxes
        doors += centres
        parts = [(lo, at), (at, hi)]
    for a, b in parts:
        sub = (a, y0, b, y1) if axis == 0 else (x0, a, x1, b)
        _split(sub, rng, cfg, walls, doors, rooms, first=False)


def _place_furniture(
    room: tuple[float, float, float, float],
    doors: list[tuple[float, float]],
    rng: np.random.Generator,
    cfg: SceneConfig,
    placed: list[Box],
) -> None:
    x0, y0, x1, y1 = room
    if min(x1 - x0, y1 - y0) < 2.6:  # corridors and small rooms stay clear
        return
    n = int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))
    for _ in range(n):
        for _try in range(12):
            name, (sx, sy, sz), against_wall = FURNITURE_KINDS[int(rng.integers(len(FURNITURE_KINDS)))]
            if rng.random() < 0.5:
                sx, sy = sy, sx
            t = cfg.wall_thickness_m / 2 + 0.02
            if against_wall:
                side = int(rng.integers(4))
                if side in (0, 1):  # against the x0 / x1 wall: thin side along x
                    if sx > sy:
                        sx, sy = sy, sx
                    cx = x0 + t + sx / 2 if side == 0 else x1 - t - sx / 2
                    cy = float(rng.uniform(y0 + t + sy / 2, max(y0 + t + sy / 2, y1 - t - sy / 2)))
                else:
                    if sy > sx:
                        sx, sy = sy, sx
                    cy = y0 + t + sy / 2 if side == 2 else y1 - t - sy / 2
                    cx = float(rng.uniform(x0 + t + sx / 2, max(x0 + t + sx / 2, x1 - t - sx / 2)))
            else:
                m = 0.9
                if x1 - x0 - 2 * m < sx or y1 - y0 - 2 * m < sy:
                    continue
                cx = float(rng.uniform(x0 + m + sx / 2, x1 - m - sx / 2))
                cy = float(rng.uniform(y0 + m + sy / 2, y1 - m - sy / 2))
            near_door = any(
                abs(dx - cx) < sx / 2 + cfg.door_clearance_m and abs(dy - cy) < sy / 2 + cfg.door_clearance_m
                for dx, dy in doors
            )
            overlaps = any(
                abs(b.center[0] - cx) < b.half[0] + sx / 2 + 0.6 and abs(b.center[1] - cy) < b.half[1] + sy / 2 + 0.6
                for b in placed
            )
            if near_door or overlaps:
                continue
            placed.append(Box((cx, cy, sz / 2), (sx / 2, sy / 2, sz / 2), name))
            break


def rasterize(
    boxes: list[Box], width: float, depth: float, resolution: float, opaque_height: float | None = None
) -> OccupancyGrid:
    """The occupancy grid of ``boxes`` over the floor [0, width] x [0, depth], with an occupied border; with
    ``opaque_height``, its ``opaque`` layer holds only the boxes at least that tall (the ones that hide a person)."""
    occ = _cells(boxes, width, depth, resolution)
    opaque = None
    if opaque_height is not None:
        opaque = _cells([b for b in boxes if 2 * b.half[2] >= opaque_height], width, depth, resolution)
    return OccupancyGrid(occupied=occ, resolution=resolution, origin=np.zeros(2), opaque=opaque)


def _cells(boxes: list[Box], width: float, depth: float, resolution: float) -> np.ndarray:
    """``(rows, cols)`` bool: the cells ``boxes`` cover on the floor [0, width] x [0, depth], and the border."""
    cols, rows = int(np.ceil(width / resolution)), int(np.ceil(depth / resolution))
    occ = np.zeros((rows, cols), dtype=bool)
    xs = (np.arange(cols) + 0.5) * resolution
    ys = (np.arange(rows) + 0.5) * resolution
    for b in boxes:
        cx, cy, _ = b.center
        hx, hy, _ = b.half
        cm = (xs >= cx - hx) & (xs <= cx + hx)
        rm = (ys >= cy - hy) & (ys <= cy + hy)
        # thin boxes still mark the cells they cross
        if not cm.any():
            cm[np.clip(int(cx / resolution), 0, cols - 1)] = True
        if not rm.any():
            rm[np.clip(int(cy / resolution), 0, rows - 1)] = True
        occ[np.ix_(rm, cm)] = True
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return occ


def inflate(grid: OccupancyGrid, radius: float) -> np.ndarray:
    """Occupied cells grown by ``radius`` metres (a disc), as a bool array: the configuration space of a disc."""
    r = int(np.ceil(radius / grid.resolution))
    if r <= 0:
        return grid.occupied.copy()
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = (xx**2 + yy**2) <= (radius / grid.resolution + 0.5) ** 2
    return ndimage.binary_dilation(grid.occupied, structure=disc)


def generate_scene(rng: np.random.Generator, cfg: SceneConfig = SceneConfig()) -> Scene:
    """A random floor plan: outer walls, BSP rooms with doors (optionally a corridor), furniture, the grid."""
    width = float(rng.uniform(cfg.min_width_m, cfg.max_width_m))
    depth = float(rng.uniform(cfg.min_depth_m, cfg.max_depth_m))
    t, h = cfg.wall_thickness_m / 2, cfg.wall_height_m / 2
    walls = [
        Box((width / 2, t, h), (width / 2, t, h), "wall"),
        Box((width / 2, depth - t, h), (width / 2, t, h), "wall"),
        Box((t, depth / 2, h), (t, depth / 2, h), "wall"),
        Box((width - t, depth / 2, h), (t, depth / 2, h), "wall"),
    ]
    doors: list[tuple[float, float]] = []
    rooms: list[tuple[float, float, float, float]] = []
    _split((0.0, 0.0, width, depth), rng, cfg, walls, doors, rooms, first=True)
    furniture: list[Box] = []
    for room in rooms:
        _place_furniture(room, doors, rng, cfg, furniture)
    walls, furniture = walls[: cfg.max_walls], furniture[: cfg.max_furniture]
    grid = rasterize(walls + furniture, width, depth, cfg.resolution_m, cfg.opaque_height_m)
    free = ~inflate(grid, 0.3)
    labels, n = ndimage.label(free)
    if n == 0:
        raise RuntimeError("generated scene has no free space")  # cannot happen with the configured sizes
    sizes = ndimage.sum(free, labels, index=np.arange(1, n + 1))
    component = labels == (1 + int(np.argmax(sizes)))
    return Scene(width, depth, tuple(walls), tuple(furniture), tuple(rooms), tuple(doors), grid, component)


def _grid_graph(free: np.ndarray) -> csr_matrix:
    """An 8-connected graph over the free cells of ``free`` (bool (rows, cols)), weights in cells."""
    rows, cols = free.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, wts = [], [], []
    for dr, dc, w in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2)), (1, -1, np.sqrt(2))):
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = free[r0:r1, c0:c1]
        b = free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        if dr == 1 and dc != 0:  # no corner cutting past an occupied cell
            a = a & free[r0 + 1 : r1 + 1, c0:c1] & free[r0:r1, c0 + dc : c1 + dc]
        ok = a & b
        s = idx[r0:r1, c0:c1][ok]
        t = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        src += [s, t]
        dst += [t, s]
        wts += [np.full(s.size, w), np.full(s.size, w)]
    n = rows * cols
    return csr_matrix((np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))), shape=(n, n))


class PathPlanner:
    """Shortest paths on the grid for a disc of ``radius`` metres. Builds the graph once per (scene, radius)."""

    def __init__(self, grid: OccupancyGrid, radius: float) -> None:
        self.grid = grid
        self.free = ~inflate(grid, radius)  # (rows, cols) bool
        self._graph = _grid_graph(self.free)

    def plan(self, start_xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray | None:
        """World (N, 2) path from start to goal through free cells (start and goal included), or None."""
        rows, cols = self.grid.shape
        s_rc, g_rc = self.grid.world_to_cell(start_xy), self.grid.world_to_cell(goal_xy)
        for rc in (s_rc, g_rc):
            if not self.grid.in_bounds(rc) or not self.free[rc[0], rc[1]]:
                return None
        s, g = int(s_rc[0] * cols + s_rc[1]), int(g_rc[0] * cols + g_rc[1])
        dist, pred = dijkstra(self._graph, indices=s, return_predecessors=True, min_only=False, limit=np.inf)
        if not np.isfinite(dist[g]):
            return None
        cells = [g]
        while cells[-1] != s:
            cells.append(int(pred[cells[-1]]))
        cells = np.array(cells[::-1])
        pts = self.grid.cell_to_world(np.stack([cells // cols, cells % cols], axis=-1))
        pts[0], pts[-1] = np.asarray(start_xy, dtype=np.float64), np.asarray(goal_xy, dtype=np.float64)
        return simplify_path(pts, self.free, self.grid)


def _segment_cells(a: np.ndarray, b: np.ndarray, grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows, cols) of the cells the segment a -> b crosses, sampled every half cell; None when it leaves the grid."""
    n = max(2, int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / (0.5 * grid.resolution))) + 1)
    t = np.linspace(0.0, 1.0, n)
    col = np.floor((a[0] + t * (b[0] - a[0]) - grid.origin[0]) / grid.resolution).astype(np.int64)
    row = np.floor((a[1] + t * (b[1] - a[1]) - grid.origin[1]) / grid.resolution).astype(np.int64)
    rows, cols = grid.shape
    if row.min() < 0 or col.min() < 0 or row.max() >= rows or col.max() >= cols:
        return None
    return row, col


def _line_free(a: np.ndarray, b: np.ndarray, free: np.ndarray, grid: OccupancyGrid) -> bool:
    cells = _segment_cells(a, b, grid)
    return cells is not None and bool(free[cells].all())


def simplify_path(pts: np.ndarray, free: np.ndarray, grid: OccupancyGrid) -> np.ndarray:
    """Drops waypoints while the straight line from the last kept one stays in ``free`` (greedy string pulling)."""
    if len(pts) > 2:  # keep only the turning points of the cell path first
        d = np.sign(np.round(np.diff(pts, axis=0), 6))
        turn = np.flatnonzero((d[1:] != d[:-1]).any(axis=1)) + 1
        pts = pts[np.concatenate([[0], turn, [len(pts) - 1]])]
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = i + 1
        while j + 1 < len(pts) and _line_free(pts[i], pts[j + 1], free, grid):
            j += 1
        out.append(pts[j])
        i = j
    return np.array(out)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angles (radians) wrapped to [-pi, pi): a float for a scalar, an array for an array."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi if np.ndim(a) else float((a + np.pi) % (2 * np.pi) - np.pi)


def path_length(path: np.ndarray) -> float:
    """Length of an ``(N, 2)`` polyline (a route or a planned path), in metres."""
    p = np.asarray(path, dtype=np.float64)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def line_of_sight(a: np.ndarray, b: np.ndarray, grid: OccupancyGrid) -> bool:
    """Whether the straight segment a -> b crosses no occupied cell (walls and furniture block sight)."""
    cells = _segment_cells(np.asarray(a, float), np.asarray(b, float), grid)
    return cells is not None and not bool(grid.occupied[cells].any())
