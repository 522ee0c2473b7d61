"""Reference controllers the benchmark is scored against, by name: ``zero``, ``servo`` and ``oracle``.

- ``zero``: the zero action (the robot stands still): what the benchmark gives for doing nothing.
- ``servo``: the central-box servo. No learning and no instruction: it turns toward the catalog box nearest the image
  centre and closes to about 1.5 m, judged by the box height. If following were trivial (the target standing still in
  front of the robot), it would score like a tracker; the guard test (``tests/sim/test_guards.py``) keeps it low.
- ``oracle``: the privileged expert of ``expert/oracle.py`` on the simulator state (the ceiling of the table).

``run_baseline("servo", "DT", n_episodes=20)`` scores one on the packaged val suite; ``refertrack-eval --baseline
servo`` prints the table. Every controller has ``reset()`` and ``act(obs, env) -> (3,) float32``, where ``obs`` is one
env's observation and ``env`` the unwrapped ``EvtTrackEnv`` (only the oracle reads its ``sim_state()``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.sim.metrics import BenchResult, aggregate


class ZeroAction:
    """Stands still."""

    def reset(self) -> None:
        pass

    def act(self, obs: dict, env) -> np.ndarray:
        return np.zeros(3, dtype=np.float32)


@dataclass(frozen=True)
class ServoConfig:
    follow_distance_m: float = 1.5  # the distance it closes to
    person_height_m: float = 1.72  # an average person, for the distance from the box height
    camera_height_m: float = 1.2  # the simulator's camera height (SimConfig.camera_height_m)
    hfov_deg: float = 90.0  # the simulator's camera (square, so also the vertical fov)
    kp_dist: float = 1.0  # 1/s: forward speed per metre of distance error
    kp_yaw: float = 3.0  # rad/s per unit of normalized horizontal offset from the centre
    max_vx: float = 1.0  # m/s, either way
    max_wz: float = 1.5  # rad/s, either way


class CentralBoxServo:
    """Turns toward the most central valid catalog box and drives to ``follow_distance_m`` of it (a ten-line IBVS
    without the instruction). Stands still when the catalog is empty."""

    def __init__(self, config: ServoConfig | None = None) -> None:
        self.config = config or ServoConfig()
        c = self.config
        f = 0.5 / math.tan(math.radians(c.hfov_deg) / 2)  # focal length in image widths
        # the normalized box height of a whole person at distance d: f * (head above + camera height) / d
        self._height_at_1m = f * c.person_height_m

    def reset(self) -> None:
        pass

    def act(self, obs: dict, env) -> np.ndarray:
        c = self.config
        boxes = np.asarray(obs["catalog.boxes"], dtype=np.float64).reshape(-1, 4)  # (K, 4) normalized xyxy
        valid = np.asarray(obs["catalog.valid"]).reshape(-1) > 0  # (K,)
        if not valid.any():
            return np.zeros(3, dtype=np.float32)
        b = boxes[valid]
        cx = 0.5 * (b[:, 0] + b[:, 2])
        k = int(np.argmin(np.abs(cx - 0.5)))
        height = max(float(b[k, 3] - b[k, 1]), 1e-3)
        distance = self._height_at_1m / height  # a clipped box (a person very close) reads as farther: a lower bound
        vx = float(np.clip(c.kp_dist * (distance - c.follow_distance_m), -c.max_vx, c.max_vx))
        wz = float(np.clip(c.kp_yaw * (0.5 - cx[k]), -c.max_wz, c.max_wz))
        return np.array([vx, 0.0, wz], dtype=np.float32)


class Oracle:
    """The privileged expert (``expert.oracle.OracleExpert``) behind the common controller interface."""

    def __init__(self) -> None:
        from lerobot_refertrack.expert.oracle import OracleExpert

        self.expert = OracleExpert()

    def reset(self) -> None:
        self.expert.reset()

    def act(self, obs: dict, env) -> np.ndarray:
        return self.expert.act(env.sim_state())


BASELINES: dict[str, type] = {"zero": ZeroAction, "servo": CentralBoxServo, "oracle": Oracle}


def make_baseline(name: str):
    """A fresh controller of the baseline ``name`` (one of ``BASELINES``)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; expected one of {sorted(BASELINES)}")
    return BASELINES[name]()


def run_baseline(
    name: str,
    split: str,
    n_episodes: int = 100,
    image_size: int = 128,
    detector: str = "sim",
    start_seed: int = 0,
    episode_length: int = 300,
    progress: bool = True,
) -> tuple[BenchResult, list[dict]]:
    """Runs baseline ``name`` on episodes ``start_seed .. start_seed + n_episodes - 1`` of the val suite of ``split``;
    returns the aggregate and the per-episode final infos (``sr``, ``tr``, ``cr``, ``end_reason``, ``seed``,
    ``steps``)."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.sim import GYM_NAMESPACE
    from lerobot_refertrack.sim.episodes import check_split

    check_split(split)
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    ctrl = make_baseline(name)
    env = gym.make(
        f"{GYM_NAMESPACE}/{split}",
        image_size=image_size,
        detector=detector,
        suite="val",
        render_mode=None,
        max_steps=episode_length,
    )
    finals: list[dict] = []
    try:
        bar = tqdm(range(start_seed, start_seed + n_episodes), desc=f"{name} {split}", unit="ep", disable=not progress)
        for seed in bar:
            obs, _ = env.reset(seed=seed)
            ctrl.reset()
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(ctrl.act(obs, env.unwrapped))
                done = bool(terminated or truncated)
            finals.append(
                {k: info[k] for k in ("sr", "tr", "cr", "end_reason")} | {"seed": seed, "steps": env.unwrapped.t}
            )
            res = aggregate(finals)
            bar.set_postfix(sr=f"{res.sr:.0f}", tr=f"{res.tr:.0f}", cr=f"{res.cr:.0f}")
    finally:
        env.close()
    return aggregate(finals), finals
