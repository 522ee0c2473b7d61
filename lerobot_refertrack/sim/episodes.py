"""Episode sampling for the three splits, from a seed alone (no rendering), and the fixed versioned val suites.

Splits:
- STT: the target only.
- DT: 1-7 distractors that each differ from the target in at least one attribute the instruction names.
- AT: 1-7 distractors identical to the target (clothes, skin, hair, accessories); the instruction is "first person you
  see" style, and every distractor starts out of the robot's view, so the target is the first person it sees.

Seeds: training episodes use seeds in ``[0, TRAIN_SEED_LIMIT)`` (``train_seeds``); the val suites under
``sim/suites/`` use seeds at or above ``VAL_SEED_BASE``, so the two never overlap.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from lerobot_refertrack.schema import ATTRIBUTES
from lerobot_refertrack.sim.humans import HAIR_COLORS, SKIN_TONES, HumanConfig, sample_attributes
from lerobot_refertrack.sim.instructions import choose_named, make_instruction
from lerobot_refertrack.sim.scene import (
    PathPlanner,
    Scene,
    SceneConfig,
    generate_scene,
    line_of_sight,
    rasterize,
    wrap_angle,
)

SPLITS: tuple[str, ...] = ("STT", "DT", "AT")
TRAIN_SEED_LIMIT = 10_000_000  # training seeds are in [0, this)
VAL_SEED_BASE = 900_000_000  # val suite seeds start here (per split: + 1_000_000 * split index)
SUITE_VERSION = 2  # bump when the generator or the motion changes what a seed produces (2: EVT-Bench walkers)


START_YAW_STREAM = 23  # the random stream of the start heading offset, apart from the episode's own


@dataclass(frozen=True)
class EpisodeConfig:
    distractor_probs: tuple[float, ...] = (0.05, 0.05, 0.05, 0.1, 0.1, 0.15, 0.5)  # P(1..7 distractors), DT/AT
    route_length_m: tuple[float, float] = (8.0, 16.0)  # the target's route length range (most end before the cap)
    route_goals: tuple[int, int] = (2, 4)  # intermediate goals per route, inclusive
    min_goal_spacing_m: float = 3.0  # consecutive route goals at least this far apart
    start_distance_m: tuple[float, float] = (1.6, 2.6)  # robot behind the target at reset
    start_yaw_offset_deg: tuple[float, float] = (0.0, 0.0)  # the robot starts turned this far (either side, uniform)
    # from facing the target: off-centre starts for collection variety (0, 0: facing it, as every val suite)
    crossing_prob: float = 0.5  # DT/AT: a distractor's route crosses the target's route (walks between them)
    crossing_start_m: tuple[float, float] = (2.5, 6.0)  # a crossing route starts this far from its crossing point
    wait_steps: tuple[int, int] = (5, 15)  # steps the target waits after its route before the episode ends
    robot_radius_m: float = 0.25  # the robot's disc
    hidden_half_angle_deg: float = 60.0  # AT distractors start outside this half-angle of the robot's heading
    max_tries: int = 200  # sampling attempts before giving up on a seed


@dataclass(frozen=True)
class HumanSpec:
    id: int
    attributes: dict[str, str]
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    accessory: tuple[float, float, float]
    route: np.ndarray  # (N, 2)
    speed: float
    pauses: tuple[tuple[float, int], ...]
    is_target: bool


@dataclass(frozen=True)
class EpisodeSpec:
    split: str
    seed: int
    scene: Scene
    humans: tuple[HumanSpec, ...]  # the target first
    robot_xy: np.ndarray  # (2,)
    robot_yaw: float
    wait_steps: int
    named_attributes: tuple[str, ...]  # what the instruction names (empty for AT)
    instructions: dict[str, str] = field(default_factory=dict)  # phrasing set -> instruction


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return split


def train_seeds(n: int, start: int = 0) -> range:
    """``n`` training seeds from ``start``: disjoint from every val suite seed."""
    if n < 0 or start < 0 or start + n > TRAIN_SEED_LIMIT:
        raise ValueError(f"train seeds must lie in [0, {TRAIN_SEED_LIMIT}), got start={start}, n={n}")
    return range(start, start + n)


def _route(
    rng: np.random.Generator, planner: PathPlanner, free: np.ndarray, scene: Scene, cfg: EpisodeConfig, start=None
) -> np.ndarray | None:
    cells = np.argwhere(free)
    pick = lambda: scene.grid.cell_to_world(cells[int(rng.integers(len(cells)))])  # noqa: E731
    pts = [pick() if start is None else np.asarray(start, float)]
    n_goals = int(rng.integers(cfg.route_goals[0], cfg.route_goals[1] + 1))
    want = float(rng.uniform(*cfg.route_length_m))
    total = 0.0
    for _ in range(n_goals * 4):
        goal = pick()
        if np.hypot(*(goal - pts[-1])) < cfg.min_goal_spacing_m:
            continue
        path = planner.plan(pts[-1], goal)
        if path is None:
            continue
        pts.extend(path[1:])
        total += float(np.hypot(*np.diff(path, axis=0).T).sum())
        if total >= want:
            break
    if len(pts) < 2 or total < cfg.route_length_m[0] * 0.6:
        return None
    route = np.array(pts)
    # trim to the wanted length
    seg = np.hypot(*np.diff(route, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] > want:
        i = int(np.searchsorted(cum, want))
        t = (want - cum[i - 1]) / max(seg[i - 1], 1e-9)
        route = np.vstack([route[:i], route[i - 1] + t * (route[i] - route[i - 1])])
    return route


def _crossing_route(
    rng: np.random.Generator,
    planner: PathPlanner,
    free: np.ndarray,
    scene: Scene,
    cfg: EpisodeConfig,
    target: np.ndarray,
) -> np.ndarray | None:
    """A route through a point of the target's route (between 25% and 75% of it), coming from one side and leaving on
    the other, so that the person walks across the target's way (and, behind it, the robot's line of sight)."""
    seg = np.hypot(*np.diff(target, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s_c = float(rng.uniform(0.25, 0.75) * cum[-1])
    i = int(np.clip(np.searchsorted(cum, s_c) - 1, 0, len(target) - 2))
    t = (s_c - cum[i]) / max(seg[i], 1e-9)
    cross = target[i] + t * (target[i + 1] - target[i])
    cells = np.argwhere(free)
    pts = scene.grid.cell_to_world(cells)  # (F, 2) free cell centres
    d = np.hypot(pts[:, 0] - cross[0], pts[:, 1] - cross[1])
    starts = np.flatnonzero((d >= cfg.crossing_start_m[0]) & (d <= cfg.crossing_start_m[1]))
    if starts.size == 0:
        return None
    p0 = pts[starts[int(rng.integers(starts.size))]]
    ahead = np.flatnonzero((d >= cfg.crossing_start_m[0]) & (((pts - cross) @ (cross - p0)) > 0))
    if ahead.size == 0:
        return None
    goal = pts[ahead[int(rng.integers(ahead.size))]]
    a, b = planner.plan(p0, cross), planner.plan(cross, goal)
    if a is None or b is None:
        return None
    return np.vstack([a, b[1:]])


def _distinct_attributes(target: dict[str, str], named: tuple[str, ...], rng: np.random.Generator) -> dict[str, str]:
    """A distractor's attributes: shares some with the target but differs in >= 1 named attribute."""
    attrs = dict(target)
    for name in ATTRIBUTES:
        if rng.random() < 0.5:
            attrs[name] = ATTRIBUTES[name][int(rng.integers(len(ATTRIBUTES[name])))]
    if all(attrs[n] == target[n] for n in named):
        name = named[int(rng.integers(len(named)))]
        others = [v for v in ATTRIBUTES[name] if v != target[name]]
        attrs[name] = others[int(rng.integers(len(others)))]
    return attrs


def _pauses(rng: np.random.Generator, length: float, hcfg: HumanConfig) -> tuple[tuple[float, int], ...]:
    n = int(rng.integers(hcfg.pause_count[0], hcfg.pause_count[1] + 1))
    at = np.sort(rng.uniform(0.15 * length, 0.85 * length, n))
    steps = rng.integers(hcfg.pause_steps[0], hcfg.pause_steps[1] + 1, n)
    return tuple((float(a), int(s)) for a, s in zip(at, steps))


def _colour(rng: np.random.Generator, pool: tuple) -> tuple[float, float, float]:
    return tuple(float(c) for c in pool[int(rng.integers(len(pool)))])


def check_start_yaw_offset(bounds_deg: tuple[float, float]) -> None:
    """A ValueError unless ``bounds_deg`` is two degrees ``0 <= lo <= hi < 90``."""
    b = tuple(bounds_deg)
    if len(b) != 2 or not 0.0 <= b[0] <= b[1] < 90.0:
        raise ValueError(f"start_yaw_offset_deg must be two degrees 0 <= lo <= hi < 90, got {b}")


def start_yaw_offset(seed: int, bounds_deg: tuple[float, float]) -> float:
    """The robot's start heading offset (radians) of episode ``seed``: uniform in ``bounds_deg``, either side, from
    its own random stream (so that (0, 0) leaves every other draw of the episode, and every suite, as it was)."""
    check_start_yaw_offset(bounds_deg)
    lo, hi = bounds_deg
    if hi == 0.0:
        return 0.0
    rng = np.random.default_rng([int(seed), START_YAW_STREAM])
    return float(np.deg2rad(rng.uniform(lo, hi)) * rng.choice([-1.0, 1.0]))


def sample_episode(
    split: str,
    seed: int,
    cfg: EpisodeConfig = EpisodeConfig(),
    scene_cfg: SceneConfig = SceneConfig(),
    hcfg: HumanConfig = HumanConfig(),
) -> EpisodeSpec:
    """The episode of ``seed`` in ``split``: deterministic, independent of image size and detector."""
    check_split(split)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng([int(seed), SPLITS.index(split), SUITE_VERSION])
    for _ in range(cfg.max_tries):
        scene = generate_scene(rng, scene_cfg)
        planner = PathPlanner(scene.grid, hcfg.radius_m + 0.05)
        free = scene.free_component & planner.free
        if free.sum() < 50:
            continue
        route = _route(rng, planner, free, scene, cfg)
        if route is None:
            continue
        heading = route[1] - route[0]
        heading /= max(np.hypot(*heading), 1e-9)
        robot_xy = None
        for _try in range(20):
            d = float(rng.uniform(*cfg.start_distance_m))
            ang = float(rng.uniform(-0.6, 0.6))
            c, s = np.cos(ang), np.sin(ang)
            back = -np.array([c * heading[0] - s * heading[1], s * heading[0] + c * heading[1]])
            cand = route[0] + d * back
            if scene.grid.is_free(cand, cfg.robot_radius_m + 0.1) and line_of_sight(cand, route[0], scene.grid):
                robot_xy = cand
                break
        if robot_xy is None:
            continue
        to_t = route[0] - robot_xy
        robot_yaw = float(np.arctan2(to_t[1], to_t[0]) + start_yaw_offset(seed, cfg.start_yaw_offset_deg))
        target_attrs = sample_attributes(rng)
        named = () if split == "AT" else choose_named(target_attrs, rng)
        skin, hair, acc = _colour(rng, SKIN_TONES), _colour(rng, HAIR_COLORS), tuple(rng.uniform(0.1, 0.9, 3))
        speed = float(rng.uniform(*hcfg.speed_mps))
        humans = [HumanSpec(0, target_attrs, skin, hair, acc, route, speed, _pauses(rng, _len(route), hcfg), True)]
        n_extra = 0 if split == "STT" else 1 + int(rng.choice(len(cfg.distractor_probs), p=cfg.distractor_probs))
        if split == "AT":  # the camera sees a person over low furniture: only walls hide one
            walls_only = rasterize(list(scene.walls), scene.width, scene.depth, scene.grid.resolution)
        ok = True
        for k in range(n_extra):
            placed = None
            crossing = bool(rng.random() < cfg.crossing_prob)
            for _try in range(30):
                r = _crossing_route(rng, planner, free, scene, cfg, route) if crossing else None
                r = _route(rng, planner, free, scene, cfg) if r is None else r
                if r is None:
                    continue
                p0 = r[0]
                if np.hypot(*(p0 - robot_xy)) < 2.5 or np.hypot(*(p0 - route[0])) < 1.0:
                    continue
                if split == "AT":
                    v = p0 - robot_xy
                    off = abs(wrap_angle(np.arctan2(v[1], v[0]) - robot_yaw))
                    side = np.array([-v[1], v[0]]) / max(float(np.hypot(*v)), 1e-9) * hcfg.radius_m * 1.5
                    seen = any(line_of_sight(robot_xy, q, walls_only) for q in (p0, p0 + side, p0 - side))
                    if off < np.deg2rad(cfg.hidden_half_angle_deg) and seen:  # edges count; seen over furniture
                        continue
                placed = r
                break
            if placed is None:
                ok = False
                break
            if split == "AT":
                a, sk, hr, ac = dict(target_attrs), skin, hair, acc
            else:
                a = _distinct_attributes(target_attrs, named, rng)
                sk, hr, ac = _colour(rng, SKIN_TONES), _colour(rng, HAIR_COLORS), tuple(rng.uniform(0.1, 0.9, 3))
            sp = speed if split == "AT" else float(rng.uniform(*hcfg.speed_mps))
            humans.append(HumanSpec(k + 1, a, sk, hr, ac, placed, sp, _pauses(rng, _len(placed), hcfg), False))
        if not ok:
            continue
        wait = int(rng.integers(cfg.wait_steps[0], cfg.wait_steps[1] + 1))
        instr_rng = np.random.default_rng([int(seed), SPLITS.index(split), SUITE_VERSION, 7])
        instructions = {
            ph: make_instruction(None if split == "AT" else target_attrs, named, instr_rng, ph)
            for ph in ("train", "heldout")
        }
        return EpisodeSpec(split, int(seed), scene, tuple(humans), robot_xy, robot_yaw, wait, named, instructions)
    raise RuntimeError(f"could not sample a {split} episode for seed {seed} in {cfg.max_tries} tries")


def _len(route: np.ndarray) -> float:
    return float(np.hypot(*np.diff(route, axis=0).T).sum())


# -- fixed suites ---------------------------------------------------------------------------------------------------
def suite_seed(split: str, index: int) -> int:
    return VAL_SEED_BASE + 1_000_000 * SPLITS.index(check_split(split)) + index


def load_suite(split: str, name: str = "val") -> dict:
    """The packaged suite ``sim/suites/{name}_{split}.json``: version, split and the episode list (seed, text)."""
    check_split(split)
    fname = f"{name}_{split}.json"
    ref = resources.files("lerobot_refertrack.sim.suites") / fname
    if not ref.is_file():
        known = sorted(
            p.name for p in resources.files("lerobot_refertrack.sim.suites").iterdir() if p.suffix == ".json"
        )
        raise ValueError(f"unknown suite {name!r} for split {split}: no {fname}; packaged suites: {known}")
    suite = json.loads(ref.read_text())
    if suite.get("version") != SUITE_VERSION:
        raise ValueError(f"suite {fname} has version {suite.get('version')}, this simulator makes {SUITE_VERSION}")
    return suite
