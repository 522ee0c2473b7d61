"""EVT-Bench metrics and episode-end rules as pure functions (numpy/Python only, no simulator state).

Definitions follow the benchmark's code (see ``docs/REFERTRACK.md``, EVT-Bench section):

- ``following`` (one step): distance to the target <= 3.0 m and the target is *facing-visible*, i.e. its visible
  (segmentation) pixel count is above 3000 of 384x384 and below 30% of the image, scaled to the resolution.
- TR: mean over episodes of (followed steps / episode steps).
- CR: fraction of episodes where the robot came within 0.5 m of the target (the episode ends there).
- SR: an episode that ends early succeeds when, at the stop, 1.0 <= d <= 3.0, the target is facing and following
  holds; at the step cap it succeeds when following holds on the last step.
- Episode end: the target finished its route and waited ``wait_steps`` (5-15); or lost (more than 20 steps beyond
  4 m, the counter resetting whenever following holds); or collision; or the 300-step cap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

REFERENCE_RESOLUTION = 384  # EVT-Bench's camera side, in pixels, for which the thresholds below are stated


@dataclass(frozen=True)
class MetricConfig:
    follow_distance_m: float = 3.0  # following needs d <= this
    min_visible_px_ref: float = 3000.0  # facing needs more visible target pixels than this, at 384x384
    max_visible_frac: float = 0.30  # facing needs fewer visible target pixels than this fraction of the image
    collision_distance_m: float = 0.5  # d < this is a collision with the target; the episode ends
    success_min_distance_m: float = 1.0  # early-stop success needs d >= this
    success_max_distance_m: float = 3.0  # early-stop success needs d <= this
    lost_distance_m: float = 4.0  # steps with d > this count towards "lost"
    lost_patience_steps: int = 20  # lost when the counter exceeds this
    max_steps: int = 300  # the episode cap

    def __post_init__(self) -> None:
        if not 0 < self.success_min_distance_m <= self.success_max_distance_m:
            raise ValueError(
                f"need 0 < success_min_distance_m <= success_max_distance_m, got "
                f"{self.success_min_distance_m}, {self.success_max_distance_m}"
            )
        if self.max_steps < 1 or self.lost_patience_steps < 0:
            raise ValueError(f"max_steps must be >= 1 and lost_patience_steps >= 0, got {self}")


def visible_px_bounds(width: int, height: int, cfg: MetricConfig = MetricConfig()) -> tuple[float, float]:
    """The (min, max) visible-pixel counts for "facing" at a ``width`` x ``height`` image, scaled from 384x384."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    area = float(width * height)
    lo = cfg.min_visible_px_ref * area / float(REFERENCE_RESOLUTION * REFERENCE_RESOLUTION)
    return lo, cfg.max_visible_frac * area


def is_facing(visible_px: float, width: int, height: int, cfg: MetricConfig = MetricConfig()) -> bool:
    """The target is facing-visible: its segmentation pixel count is inside the scaled bounds (exclusive)."""
    lo, hi = visible_px_bounds(width, height, cfg)
    return bool(lo < visible_px < hi)


def is_following(distance_m: float, facing: bool, cfg: MetricConfig = MetricConfig()) -> bool:
    """One step of following: the target is within ``follow_distance_m`` and facing-visible."""
    return bool(facing and distance_m <= cfg.follow_distance_m)


def is_collision(distance_m: float, cfg: MetricConfig = MetricConfig()) -> bool:
    """The robot came within ``collision_distance_m`` of the target."""
    return bool(distance_m < cfg.collision_distance_m)


def update_lost_counter(counter: int, distance_m: float, following: bool, cfg: MetricConfig = MetricConfig()) -> int:
    """The lost counter after one step: reset by following, incremented while d > ``lost_distance_m``."""
    if following:
        return 0
    return counter + 1 if distance_m > cfg.lost_distance_m else counter


def is_lost(counter: int, cfg: MetricConfig = MetricConfig()) -> bool:
    """Lost once the counter exceeds ``lost_patience_steps``."""
    return counter > cfg.lost_patience_steps


def route_wait_done(steps_since_route_end: int | None, wait_steps: int) -> bool:
    """The target finished its route (``steps_since_route_end`` is not None) and has waited ``wait_steps``."""
    return steps_since_route_end is not None and steps_since_route_end >= wait_steps


def end_reason(
    step: int,
    collision: bool,
    lost: bool,
    route_done: bool,
    cfg: MetricConfig = MetricConfig(),
) -> str | None:
    """Why the episode ends after ``step`` steps (1-based), or None. Order: collision, lost, route end, cap."""
    if collision:
        return "collision"
    if lost:
        return "lost"
    if route_done:
        return "route_end"
    if step >= cfg.max_steps:
        return "max_steps"
    return None


def is_success(
    reason: str,
    distance_m: float,
    facing: bool,
    following: bool,
    cfg: MetricConfig = MetricConfig(),
) -> bool:
    """SR of one episode from its last step. At the cap: following; earlier: distance band, facing and following."""
    if reason == "max_steps":
        return bool(following)
    if reason in ("collision", "lost"):
        return False
    if reason != "route_end":
        raise ValueError(f"unknown end reason {reason!r}; expected collision, lost, route_end or max_steps")
    in_band = cfg.success_min_distance_m <= distance_m <= cfg.success_max_distance_m
    return bool(in_band and facing and following)


def tracking_rate(following_steps: int, episode_steps: int) -> float:
    """Followed steps over episode steps for one episode."""
    if episode_steps <= 0:
        raise ValueError(f"episode_steps must be positive, got {episode_steps}")
    if not 0 <= following_steps <= episode_steps:
        raise ValueError(f"following_steps must be in [0, {episode_steps}], got {following_steps}")
    return following_steps / episode_steps


@dataclass(frozen=True)
class BenchResult:
    sr: float  # success rate, percent
    tr: float  # tracking rate, percent
    cr: float  # collision rate, percent
    episodes: int  # how many episodes were aggregated


def aggregate(finals: Sequence[dict]) -> BenchResult:
    """SR / TR / CR in percent over final infos, each a dict with ``sr`` (0/1), ``tr`` (0..1) and ``cr`` (0/1)."""
    if not finals:
        raise ValueError("aggregate needs at least one episode's final info")
    for i, f in enumerate(finals):
        missing = [k for k in ("sr", "tr", "cr") if k not in f]
        if missing:
            raise ValueError(f"final info {i} lacks {missing}; got keys {sorted(f)}")
    n = len(finals)
    return BenchResult(
        sr=100.0 * sum(float(f["sr"]) for f in finals) / n,
        tr=100.0 * sum(float(f["tr"]) for f in finals) / n,
        cr=100.0 * sum(float(f["cr"]) for f in finals) / n,
        episodes=n,
    )


def format_table(results: dict[str, BenchResult], method: str = "policy") -> str:
    """The EVT-Bench table row(s): ``| Method | STT | DT | AT |`` with ``SR / TR / CR`` per split present."""
    splits = [s for s in ("STT", "DT", "AT") if s in results] + [s for s in results if s not in ("STT", "DT", "AT")]
    head = "| Method | " + " | ".join(f"{s} (SR / TR / CR)" for s in splits) + " |"
    sep = "|---|" + "---|" * len(splits)
    cells = " | ".join(f"{results[s].sr:.1f} / {results[s].tr:.1f} / {results[s].cr:.1f}" for s in splits)
    counts = ", ".join(f"{s}: {results[s].episodes} episodes" for s in splits)
    return f"{head}\n{sep}\n| {method} | {cells} |\n\n({counts})"
