"""One expert episode in ``evt_track``, recorded as dataset frames (``schema.dataset_features`` layout).

The catalog of every frame comes from the detector model (``perception.sim_detector``), never from the ground truth:
the same top-K rows the env shows the policy, shuffled deterministically per (episode, step) with
``perception.catalog.shuffle_catalog``. Labels: the target slot is the row holding the detection of the target
(``K`` = ``<NO_EXIST>`` when the detector missed it or cut it from the top K), the target box is that row's box (zeros
when absent), the attributes are the target's attribute ids. The action is the oracle's command for that frame,
whoever drives: a ``Driver`` (``NoisyExpert``, or the policy of ``refertrack-dagger``) may execute another command,
and the frames then show the states it leads to, labelled with what the oracle would do there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.expert.oracle import OracleConfig, OracleExpert
from lerobot_refertrack.perception.catalog import labeled_catalog
from lerobot_refertrack.perception.sim_detector import SimDetector, SimDetectorConfig
from lerobot_refertrack.sim.free_space import free_space

SHUFFLE_STREAM = 17  # rng stream id of the catalog shuffle: rng(seed, episode, step, SHUFFLE_STREAM)
NOISE_STREAM = 31  # rng stream id of the executed-command noise: rng(seed, episode, step, NOISE_STREAM)


@dataclass
class EpisodeJob:
    index: int  # global episode index in the collection (sets the shuffle stream)
    split: str  # STT, DT or AT
    env_seed: int  # the env's reset seed (a training seed)
    seed: int  # the collection seed


@dataclass
class EpisodeRecord:
    job: EpisodeJob
    success: bool  # the episode's SR
    tr: float  # its tracking rate
    end_reason: str
    instruction: str
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # key -> (T, ...) arrays in schema layout

    @property
    def num_frames(self) -> int:
        return int(len(self.frames[schema.ACTION_KEY]))


def attribute_ids(attributes: dict) -> np.ndarray:
    """``{name: value}`` (schema.ATTRIBUTES vocabulary) -> ``(A,)`` int64 ids, -1 where the value is unknown."""
    out = np.full(len(schema.ATTRIBUTE_NAMES), -1, dtype=np.int64)
    for k, name in enumerate(schema.ATTRIBUTE_NAMES):
        value = attributes.get(name)
        if value is not None and value in schema.ATTRIBUTES[name]:
            out[k] = schema.ATTRIBUTES[name].index(value)
    return out


class Driver(Protocol):
    """What moves the robot while the expert labels: ``act`` returns the executed command (the label stays the
    expert's ``expert_action``). None in ``EpisodeRunner`` = the expert drives. A driver that is a policy also sets
    ``tvbi_box`` ((4,) normalized xyxy, zeros for ``<NO_EXIST>``) in ``act``: the box its TVBI queue received, which
    ``schema.TVBI_BOX_KEY`` records; without it the column holds the target's box (the history a perfect referrer
    would have)."""

    def reset(self, job: EpisodeJob) -> None: ...

    def act(self, obs: dict, instruction: str, expert_action: np.ndarray, job: EpisodeJob, step: int) -> np.ndarray: ...


@dataclass
class NoisyExpert:
    """The expert's command plus zero-mean Gaussian noise of ``std`` per axis ([vx, vy, wz], SI units), seeded per
    (collection seed, episode, step): the robot wanders off the expert's path, the labels do not."""

    std: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.std) != 3 or any(not np.isfinite(v) or v < 0 for v in self.std):
            raise ValueError(f"action noise must be three finite std >= 0 for [vx, vy, wz], got {self.std}")

    def reset(self, job: EpisodeJob) -> None:
        pass

    def act(self, obs: dict, instruction: str, expert_action: np.ndarray, job: EpisodeJob, step: int) -> np.ndarray:
        rng = np.random.default_rng([job.seed, job.index, step, NOISE_STREAM])
        noise = rng.normal(0.0, 1.0, 3) * np.asarray(self.std, dtype=np.float64)
        return (np.asarray(expert_action, dtype=np.float64) + noise).astype(np.float32)


class EpisodeRunner:
    """Keeps one env per split (built on first use) and runs expert episodes in them."""

    def __init__(
        self,
        image_size: int,
        num_slots: int,
        detector: SimDetectorConfig | None = None,
        oracle: OracleConfig | None = None,
        max_episode_steps: int | None = None,
        driver: Driver | None = None,
        start_yaw_offset_deg: tuple[float, float] = (0.0, 0.0),
        start_distance_m: tuple[float, float] | None = None,
    ) -> None:
        self.image_size, self.num_slots, self.max_episode_steps = image_size, num_slots, max_episode_steps
        self.start_yaw_offset_deg = tuple(float(v) for v in start_yaw_offset_deg)  # off-centre starts (degrees)
        self.start_distance_m = None if start_distance_m is None else tuple(float(v) for v in start_distance_m)
        self.driver = driver  # None: the expert's own command is executed
        base = detector or SimDetectorConfig()
        self.detector_config = SimDetectorConfig(
            **{**base.__dict__, "image_width": image_size, "image_height": image_size}
        )
        self.oracle_config = oracle or OracleConfig()
        self._envs: dict[str, tuple] = {}

    def _env(self, split: str):
        if split not in self._envs:
            import gymnasium as gym

            import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
            from lerobot_refertrack.sim import GYM_NAMESPACE

            detector = SimDetector(self.detector_config)
            from lerobot_refertrack.sim.env import SimConfig
            from lerobot_refertrack.sim.episodes import EpisodeConfig
            from lerobot_refertrack.sim.metrics import MetricConfig

            # the env's own cap (gym.make's max_episode_steps would bypass the env's end-of-episode metrics)
            steps = MetricConfig().max_steps if self.max_episode_steps is None else self.max_episode_steps
            config = SimConfig(
                metrics=MetricConfig(max_steps=steps),
                episode=EpisodeConfig(
                    start_yaw_offset_deg=self.start_yaw_offset_deg,
                    start_distance_m=self.start_distance_m or EpisodeConfig.start_distance_m,
                ),
            )
            env = gym.make(
                f"{GYM_NAMESPACE}/{split}",
                image_size=self.image_size,
                num_slots=self.num_slots,
                detector=detector,
                render_mode=None,
                config=config,
            )
            self._envs[split] = (env, detector)
        return self._envs[split]

    def env(self, split: str):
        """The env of ``split`` (built on first use), as ``run`` steps it: a driver may read its simulator state."""
        return self._env(split)[0]

    def run(self, job: EpisodeJob) -> EpisodeRecord:
        env, detector = self._env(job.split)
        expert = OracleExpert(self.oracle_config)
        obs, info = env.reset(seed=job.env_seed)
        expert.reset()
        instruction = str(env.unwrapped.task_description)
        if self.driver is not None:
            self.driver.reset(job)
        wh = (self.image_size, self.image_size)
        free_cfg = env.unwrapped.free_space_config  # the camera's columns
        cols: dict[str, list] = {k: [] for k in schema.dataset_features(self.num_slots, self.image_size)}
        done = False
        step = 0
        while not done:
            state = env.unwrapped.sim_state()
            action = expert.act(state)
            rng = np.random.default_rng([job.seed, job.index, step, SHUFFLE_STREAM])
            cat, slot = labeled_catalog(
                detector.last_boxes,
                detector.last_track_ids,
                detector.last_sources,
                state.target.id,
                wh,
                self.num_slots,
                rng,
            )
            cols[schema.IMAGE_KEY].append(obs["pixels"]["front"])
            cols[schema.STATE_KEY].append(np.asarray(obs["agent_pos"], dtype=np.float32))
            cols[schema.CATALOG_BOXES_KEY].append(schema.catalog_boxes_flat(cat.boxes))  # (4K,)
            cols[schema.CATALOG_VALID_KEY].append(cat.valid)
            cols[schema.CATALOG_TRACK_ID_KEY].append(cat.track_id)
            cols[schema.TARGET_SLOT_KEY].append(np.array([slot], dtype=np.int64))
            box = cat.boxes[slot] if slot < self.num_slots else np.zeros(4, dtype=np.float32)
            cols[schema.TARGET_BOX_KEY].append(box.astype(np.float32))
            cols[schema.TARGET_ATTRS_KEY].append(attribute_ids(state.target.attributes))
            cols[schema.FREE_SPACE_KEY].append(free_space(state, free_cfg))
            cols[schema.SAMPLE_IS_QA_KEY].append(np.zeros(1, dtype=np.float32))
            cols[schema.ACTION_KEY].append(action.astype(np.float32))
            executed = action
            if self.driver is not None:
                executed = self.driver.act(obs, instruction, action, job, step)
                expert.observe_executed(executed)
            queued = getattr(self.driver, "tvbi_box", None)  # a policy driver's queue; else the ideal history, box
            cols[schema.TVBI_BOX_KEY].append(np.asarray(box if queued is None else queued, dtype=np.float32))
            obs, _, terminated, truncated, info = env.step(executed)
            done = bool(terminated or truncated)
            step += 1
        frames = {k: np.stack(v) for k, v in cols.items()}
        return EpisodeRecord(
            job=job,
            success=bool(info.get("sr", info.get("is_success", False))),
            tr=float(info.get("tr", 0.0)),
            end_reason=str(info.get("end_reason", "")),
            instruction=instruction,
            frames=frames,
        )

    def close(self) -> None:
        for env, _ in self._envs.values():
            env.close()
        self._envs.clear()
