"""IBVS: a classical image-based visual-servoing follower on the catalog (a baseline, not a learned method).

As classical trackers are, it is given the target's box in the first frame. It picks the catalog row that overlaps
that box most, keeps that row's track id, and every step servos on the box of that id (the nearest box to the last
one when the id is gone). When no box is left it keeps its last command for ``coast_steps``, then turns towards where
the target was last seen; a target not visible in the first frame is never locked onto. Two image features drive a
differential command (``vy = 0``, so it runs on a holonomic and a differential base alike):

- the box centre's horizontal offset from the image centre -> yaw rate ``wz = -k_yaw * (u - 0.5) * hfov``;
- the box height ``h`` against the height ``h*`` it has at the desired distance: a person of height ``H`` at depth
  ``Z`` spans ``h = H * f / Z`` of the frame, with ``f = 0.5 / tan(hfov / 2)``, so ``Z / Z* = h* / h`` and
  ``vx = k_dist * (h* / h - 1) * Z*`` (a proportional law on the estimated depth error, in metres).

Every number is a ``IBVSConfig`` field set from geometry (camera, person height, the benchmark's follow band), not
tuned on the val suites. Pure numpy; the pieces are pure functions tested alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IBVSConfig:
    hfov_deg: float = 90.0  # camera field of view (evt_track: 90, square, so also the vertical one)
    person_height_m: float = 1.7  # assumed height of the followed person (a box is its visible height)
    desired_distance_m: float = 2.0  # Z*: the middle of EVT-Bench's 1-3 m success band
    k_yaw: float = 1.5  # 1/s: yaw rate per radian of horizontal bearing error
    # 1/s: forward speed per metre of estimated depth error. A proportional law lags a walker by v / k_dist: 0.73 m at
    # evt_track's fastest walking speed (1.1 m/s), which keeps Z* + lag under EVT-Bench's 3 m following limit.
    k_dist: float = 1.5
    max_vx: float = 1.5  # m/s: forward command limit (evt_track's before it took EVT-Bench's 3.75; kept for this law)
    min_vx: float = -0.5  # m/s: backing-up limit
    max_wz: float = 1.2  # rad/s: yaw-rate limit
    search_wz: float = 0.6  # rad/s: turn rate towards the side the target was last seen on, while it is unseen
    coast_steps: int = 10  # steps (1 s) the last command is kept when the box vanishes (a door frame, a crossing
    # person) before searching
    gate: float = float("inf")  # normalized centre distance beyond which the nearest box is not taken when the id is
    # gone; inf: the nearest box, whatever the distance (the rule)
    min_iou_first: float = 0.1  # the first-frame box must overlap a catalog row by at least this IoU

    def __post_init__(self) -> None:
        if not 0 < self.hfov_deg < 180:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if self.person_height_m <= 0 or self.desired_distance_m <= 0:
            raise ValueError(
                f"person_height_m and desired_distance_m must be > 0, got {self.person_height_m}, "
                f"{self.desired_distance_m}"
            )
        if self.min_vx > 0 or self.max_vx <= 0 or self.max_wz <= 0 or self.gate <= 0 or self.coast_steps < 0:
            raise ValueError(f"need min_vx <= 0 < max_vx, max_wz > 0, gate > 0 and coast_steps >= 0, got {self}")

    @property
    def desired_height(self) -> float:
        """h*: the normalized box height of a ``person_height_m`` person at ``desired_distance_m``."""
        f = 0.5 / math.tan(math.radians(self.hfov_deg) / 2.0)
        return min(1.0, self.person_height_m * f / self.desired_distance_m)


def _check_box(box: np.ndarray, name: str = "box") -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"{name} must be a finite (4,) normalized xyxy box, got {b.tolist()}")
    if b[2] < b[0] or b[3] < b[1]:
        raise ValueError(f"{name} is inverted (expected x2 >= x1, y2 >= y1): {b.tolist()}")
    return b


def box_features(box: np.ndarray) -> tuple[float, float]:
    """(u, h): the box centre's normalized x and its normalized height. box: (4,) normalized xyxy."""
    b = _check_box(box)
    return 0.5 * (b[0] + b[2]), b[3] - b[1]


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two xyxy boxes (0 when both are empty)."""
    a, b = _check_box(a, "a"), _check_box(b, "b")
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def ibvs_command(box: np.ndarray, config: IBVSConfig = IBVSConfig()) -> np.ndarray:
    """The (3,) float32 body command [vx, 0, wz] that centres ``box`` and brings its height to ``h*``."""
    u, h = box_features(box)
    if h <= 0:
        raise ValueError(f"box has zero height: {np.asarray(box).tolist()}")
    bearing = (u - 0.5) * math.radians(config.hfov_deg)  # rad, positive to the right of the image centre
    wz = float(np.clip(-config.k_yaw * bearing, -config.max_wz, config.max_wz))  # wz > 0 turns left
    depth_err = (config.desired_height / h - 1.0) * config.desired_distance_m  # Z - Z*, metres
    vx = float(np.clip(config.k_dist * depth_err, config.min_vx, config.max_vx))
    return np.array([vx, 0.0, wz], dtype=np.float32)


def search_command(last_u: float | None, config: IBVSConfig = IBVSConfig()) -> np.ndarray:
    """No target box: stand still and turn towards the side it was last seen on (left when never seen)."""
    side = 1.0 if last_u is None or last_u < 0.5 else -1.0
    return np.array([0.0, 0.0, side * config.search_wz], dtype=np.float32)


def first_slot(target_box: np.ndarray, boxes: np.ndarray, valid: np.ndarray, min_iou: float) -> int | None:
    """The valid catalog row that overlaps ``target_box`` most (at least ``min_iou``), or None."""
    best, best_iou = None, min_iou
    for k in np.flatnonzero(np.asarray(valid) > 0):
        v = iou(target_box, boxes[k])
        if v >= best_iou:
            best, best_iou = int(k), v
    return best


def track_slot(
    boxes: np.ndarray,
    valid: np.ndarray,
    track_ids: np.ndarray,
    track_id: int | None,
    last_box: np.ndarray | None,
    gate: float,
) -> int | None:
    """The row of ``track_id``; when the id is gone, the valid row whose centre is nearest the last box's (within
    ``gate``); else None. boxes: (K, 4) normalized xyxy; valid, track_ids: (K,)."""
    rows = np.flatnonzero(np.asarray(valid) > 0)
    if track_id is not None and track_id >= 0:
        hit = [int(k) for k in rows if int(track_ids[k]) == track_id]
        if hit:
            return hit[0]
    if last_box is None or rows.size == 0:
        return None
    c_last = np.array([(last_box[0] + last_box[2]) / 2, (last_box[1] + last_box[3]) / 2])
    centres = np.stack([(boxes[rows, 0] + boxes[rows, 2]) / 2, (boxes[rows, 1] + boxes[rows, 3]) / 2], axis=1)
    d = np.hypot(*(centres - c_last).T)
    i = int(np.argmin(d))
    return int(rows[i]) if d[i] <= gate else None


class IBVSFollower:
    """``reset(first_target_box, catalog)`` once per episode, then ``act(catalog) -> (action, slot)`` per step.

    A catalog is ``(boxes (K, 4), valid (K,), track_id (K,))``; ``slot`` is the followed row, ``K`` when none.
    """

    def __init__(self, config: IBVSConfig | None = None) -> None:
        self.config = config or IBVSConfig()
        self.track_id: int | None = None
        self.last_box: np.ndarray | None = None
        self.last_cmd = np.zeros(3, dtype=np.float32)
        self.unseen = 0  # steps since the followed box was last seen

    def reset(self, first_target_box: np.ndarray | None, boxes: np.ndarray, valid: np.ndarray, track_ids) -> None:
        self.track_id, self.last_box = None, None
        self.last_cmd, self.unseen = np.zeros(3, dtype=np.float32), 0
        if first_target_box is None:
            return
        k = first_slot(_check_box(first_target_box, "first_target_box"), boxes, valid, self.config.min_iou_first)
        if k is not None:
            self.track_id = int(track_ids[k]) if int(track_ids[k]) >= 0 else None
            self.last_box = np.asarray(boxes[k], dtype=np.float64)

    def act(self, boxes: np.ndarray, valid: np.ndarray, track_ids: np.ndarray) -> tuple[np.ndarray, int]:
        K = len(valid)
        k = track_slot(boxes, valid, track_ids, self.track_id, self.last_box, self.config.gate)
        if k is None or (boxes[k][3] - boxes[k][1]) <= 0:
            self.unseen += 1
            if self.last_box is not None and self.unseen <= self.config.coast_steps:
                return self.last_cmd.copy(), K  # coast: the target is probably where it was going
            last_u = None if self.last_box is None else 0.5 * (self.last_box[0] + self.last_box[2])
            return search_command(last_u, self.config), K
        self.last_box = np.asarray(boxes[k], dtype=np.float64)
        if int(track_ids[k]) >= 0:
            self.track_id = int(track_ids[k])  # a re-associated box hands its id over
        self.unseen = 0
        self.last_cmd = ibvs_command(boxes[k], self.config)
        return self.last_cmd.copy(), k
