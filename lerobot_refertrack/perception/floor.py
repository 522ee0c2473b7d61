"""Free space per image column from the camera alone: where the floor's colour ends, projected onto the floor plane.

Appearance-based obstacle detection after Ulrich and Nourbakhsh 2000 ("Appearance-based obstacle detection with
monocular color vision"): a pixel whose colour is the floor's is floor, anything else is an obstacle. With a pinhole
camera at a known height and pitch over a flat floor, the lowest non-floor row of an image column gives the distance
to the obstacle along that column's bearing, the same quantity as the simulator's label (``sim/free_space.py``), so
the free-space steering (``avoid.py``) can read it instead of the true scan (``steer_free_space='floor'``).

The floor's colour is learned per episode, not given: in every frame, each column strip's bottom rows (people's
boxes left out) give a candidate colour, scored by how much of the image below the horizon has it minus
``above_penalty`` times how much above the horizon has it (the floor never shows above the horizon, the row set by
the camera's pitch; walls do). Scores are summed per colour bin over the episode, and the bin with the largest sum
is the floor. People are not obstacles here, as in the label: rows inside a catalog box are skipped.

Limits: a floor of one colour (a patterned or textured floor breaks it), a camera without roll over a flat floor, and no
floor closer than the bottom row's ground distance (``h / tan(pitch + vfov / 2)``, 1.2 m for the sim's level camera
at 1.2 m): an obstacle nearer than that fills the bottom row and reads as ``near_fraction`` of that distance. 0.6 is
the median of the true scan's ratio there, on IBVS rollouts of 24 training-seed episodes (not the val suites); 0
would put an obstacle point at the robot's centre, inside every corridor the steering checks, and block every drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_refertrack import schema


def column_bearings(columns: int, hfov_deg: float) -> np.ndarray:
    """(columns,) pinhole bearings (radians, left positive) of the centres of ``columns`` equal image column strips
    of a camera with horizontal field of view ``hfov_deg``: the geometry of the free-space label and of this scan."""
    u = (np.arange(columns) + 0.5) / columns  # (F,) strip centres in [0, 1]
    return np.arctan((1.0 - 2.0 * u) * math.tan(math.radians(hfov_deg) / 2))


def strip_edges(width: int, columns: int) -> np.ndarray:
    """(columns + 1,) pixel edges of ``columns`` equal column strips of an image ``width`` pixels wide."""
    return np.linspace(0, width, columns + 1).astype(int)


@dataclass(frozen=True)
class FloorScanConfig:
    columns: int = schema.FREE_SPACE_COLUMNS  # image column strips, left to right (the label's width)
    max_range_m: float = schema.FREE_SPACE_RANGE_M  # distances are clipped here (the label's ceiling)
    hfov_deg: float = 90.0  # the camera's horizontal field of view (the sim's)
    vfov_deg: float = 90.0  # its vertical field of view (the sim's square image: the same)
    camera_height_m: float = 1.2  # the optical centre above the floor (sim/world.py)
    camera_pitch_deg: float = 0.0  # downwards positive; the sim's camera is level
    color_tol: float = 0.08  # a floor pixel's largest RGB channel difference to the floor colour, in [0, 1]
    floor_fraction: float = 0.5  # a strip's row is floor when this share of its pixels (boxes left out) is
    ref_rows: int = 6  # bottom rows that give each strip's candidate floor colour
    min_ref_pixels: int = 8  # a strip with fewer pixels outside people's boxes there gives no candidate
    above_penalty: float = 2.0  # weight of a candidate's share above the horizon in its score
    min_score: float = 0.05  # candidates scoring below this do not vote
    vote_bin: float = 0.06  # colour bin width of the episode's votes
    near_fraction: float = 0.6  # a strip whose bottom row is not floor reads this share of the bottom row's distance
    box_margin: float = 0.0  # people's boxes are widened by this share of their width and height on each side

    def __post_init__(self) -> None:
        if self.columns < 1 or self.max_range_m <= 0 or self.camera_height_m <= 0:
            raise ValueError(
                f"FloorScanConfig needs columns >= 1, max_range_m > 0 and camera_height_m > 0, got {self.columns}, "
                f"{self.max_range_m}, {self.camera_height_m}"
            )
        if not (0 < self.hfov_deg < 180 and 0 < self.vfov_deg < 180 and -90 < self.camera_pitch_deg < 90):
            raise ValueError(
                f"FloorScanConfig needs 0 < hfov_deg, vfov_deg < 180 and -90 < camera_pitch_deg < 90, got "
                f"{self.hfov_deg}, {self.vfov_deg}, {self.camera_pitch_deg}"
            )
        if not (0 < self.color_tol <= 1 and 0 < self.floor_fraction <= 1 and self.vote_bin > 0):
            raise ValueError(
                f"FloorScanConfig needs 0 < color_tol <= 1, 0 < floor_fraction <= 1 and vote_bin > 0, got "
                f"{self.color_tol}, {self.floor_fraction}, {self.vote_bin}"
            )
        if not 0 <= self.box_margin <= 1:  # NaN too
            raise ValueError(f"FloorScanConfig needs 0 <= box_margin <= 1 (a share of the box), got {self.box_margin}")
        if self.ref_rows < 1 or self.min_ref_pixels < 1 or self.above_penalty < 0 or not 0 < self.near_fraction <= 1:
            raise ValueError(
                f"FloorScanConfig needs ref_rows >= 1, min_ref_pixels >= 1, above_penalty >= 0 and 0 < near_fraction "
                f"<= 1, got {self.ref_rows}, {self.min_ref_pixels}, {self.above_penalty}, {self.near_fraction}"
            )

    def bearings(self) -> np.ndarray:
        """(F,) radians of the strips' centres relative to the heading, left (positive) to right."""
        return column_bearings(self.columns, self.hfov_deg)

    def row_distances(self, height: int) -> np.ndarray:
        """(height,) forward ground distance (m) of each image row's centre, inf at and above the horizon."""
        fy = (height / 2) / math.tan(math.radians(self.vfov_deg) / 2)
        below = math.radians(self.camera_pitch_deg) + np.arctan((np.arange(height) + 0.5 - height / 2) / fy)  # (H,)
        with np.errstate(divide="ignore"):
            return np.where(below > 0, self.camera_height_m / np.tan(np.maximum(below, 1e-9)), np.inf)


def person_mask(shape: tuple[int, int], boxes: np.ndarray, valid: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(H, W) bool: the pixels inside the valid normalized xyxy ``boxes`` (K, 4), each widened by ``margin`` times
    its width and height on every side."""
    h, w = shape
    mask = np.zeros((h, w), dtype=bool)
    for (x0, y0, x1, y1), v in zip(boxes, valid, strict=True):
        if v > 0:
            dx, dy = margin * (x1 - x0), margin * (y1 - y0)
            x0, y0, x1, y1 = x0 - dx, y0 - dy, x1 + dx, y1 + dy
            c0, c1 = max(int(x0 * w), 0), min(int(math.ceil(x1 * w)), w)
            r0, r1 = max(int(y0 * h), 0), min(int(math.ceil(y1 * h)), h)
            mask[r0:r1, c0:c1] = True
    return mask


class FloorScan:
    """Per-env floor colour votes and the scan of each frame. ``reset()`` at every episode start."""

    def __init__(self, config: FloorScanConfig | None = None, batch_size: int = 1) -> None:
        self.config = config or FloorScanConfig()
        self.batch_size = batch_size
        self.reset()

    def reset(self) -> None:
        self.votes: list[dict[tuple[int, ...], tuple[float, np.ndarray]]] = [{} for _ in range(self.batch_size)]

    def floor_colour(self, b: int) -> np.ndarray | None:
        """(3,) env ``b``'s floor colour so far (the most voted bin's mean), None before any vote."""
        votes = self.votes[b]
        if not votes:
            return None
        weight, total = max(votes.values(), key=lambda v: v[0])
        return total / weight

    def _vote(self, b: int, image: np.ndarray, people: np.ndarray, ground: np.ndarray, edges: np.ndarray) -> None:
        """Adds this frame's candidate floor colours (one per strip) to env ``b``'s votes; ``ground`` (H,) the rows'
        floor distances, ``edges`` the strips' pixel edges."""
        cfg = self.config
        h, w, _ = image.shape
        horizon = int(np.isinf(ground).sum())  # rows above the horizon (h // 2 for a level camera)
        below, above = image[horizon:][~people[horizon:]], image[:horizon][~people[:horizon]]  # (n, 3) each
        half = h * w / 2  # pixels per half image, people's included: shares of the image
        for c0, c1 in zip(edges[:-1], edges[1:], strict=True):
            keep = ~people[-cfg.ref_rows :, c0:c1]
            if keep.sum() < cfg.min_ref_pixels:
                continue
            cand = np.median(image[-cfg.ref_rows :, c0:c1][keep], axis=0)  # (3,)
            share_below = (np.abs(below - cand).max(-1) < cfg.color_tol).sum() / half
            share_above = (np.abs(above - cand).max(-1) < cfg.color_tol).sum() / half
            score = share_below - cfg.above_penalty * share_above
            if score >= cfg.min_score:
                key = tuple((cand / cfg.vote_bin).astype(int))
                weight, total = self.votes[b].get(key, (0.0, np.zeros(3)))
                self.votes[b][key] = (weight + score, total + score * cand)

    def _scan(
        self, image: np.ndarray, people: np.ndarray, floor: np.ndarray | None, ground: np.ndarray, edges: np.ndarray
    ) -> np.ndarray:
        """(F,) metres for one (H, W, 3) frame in [0, 1] whose floor colour is ``floor``; without one, and where a
        strip's bottom row is not floor, ``near_fraction`` of the bottom row's distance (the nearest seen)."""
        cfg = self.config
        h = image.shape[0]
        slant = 1.0 / np.cos(cfg.bearings())  # (F,) ray length per metre forward
        near = np.clip(cfg.near_fraction * ground[-1] * slant, 0.0, cfg.max_range_m).astype(np.float32)  # (F,)
        if floor is None:
            return near
        is_floor = np.abs(image - floor).max(-1) < cfg.color_tol  # (H, W)
        out = np.empty(cfg.columns, dtype=np.float32)
        for c, (c0, c1) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            known = (~people[:, c0:c1]).sum(1)  # (H,) pixels per row outside people's boxes
            floor_px = (is_floor[:, c0:c1] & ~people[:, c0:c1]).sum(1)
            passes = (floor_px >= cfg.floor_fraction * known) | (known == 0)  # (H,) rows all in a box pass
            passes &= np.isfinite(ground)  # the floor ends at the horizon
            blocked = np.flatnonzero(~passes[::-1])  # rows from the bottom that are not floor
            if blocked.size and blocked[0] == 0:
                out[c] = near[c]
                continue
            top = h - blocked[0] if blocked.size else 0  # the highest floor row of the run from the bottom
            out[c] = ground[top] * slant[c] if np.isfinite(ground[top]) else cfg.max_range_m
        return np.clip(out, 0.0, cfg.max_range_m)

    def __call__(self, images: np.ndarray, boxes: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """(B, F) float32 metres of free floor per strip for (B, 3, H, W) frames in [0, 1] and their catalogs
        (B, K, 4) normalized xyxy, (B, K) valid. Each frame first votes for its env's floor colour."""
        images = np.asarray(images, dtype=np.float32)
        if images.ndim != 4 or images.shape[:2] != (self.batch_size, 3) or not np.isfinite(images).all():
            raise ValueError(
                f"floor scan images must be finite (B={self.batch_size}, 3, H, W) in [0, 1], got {images.shape}"
            )
        if images.min() < 0 or images.max() > 1:
            raise ValueError(
                f"floor scan images must be in [0, 1] (divide uint8 frames by 255), got values in "
                f"[{images.min():.3g}, {images.max():.3g}]"
            )
        boxes, valid = np.asarray(boxes, dtype=np.float32), np.asarray(valid, dtype=np.float32)
        if boxes.shape[0] != self.batch_size or boxes.shape[-1] != 4 or valid.shape != boxes.shape[:2]:
            raise ValueError(
                f"floor scan catalogs must be (B={self.batch_size}, K, 4) boxes and (B, K) valid, got "
                f"{boxes.shape} and {valid.shape}"
            )
        out = np.empty((self.batch_size, self.config.columns), dtype=np.float32)
        h, w = images.shape[-2:]
        ground, edges = self.config.row_distances(h), strip_edges(w, self.config.columns)  # (H,), (F + 1,)
        for b in range(self.batch_size):
            image = images[b].transpose(1, 2, 0)  # (H, W, 3)
            people = person_mask((h, w), boxes[b], valid[b], self.config.box_margin)
            self._vote(b, image, people, ground, edges)
            out[b] = self._scan(image, people, self.floor_colour(b), ground, edges)
        return out
