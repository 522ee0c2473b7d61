"""``EvtTrackRobot``: a LeRobot ``Robot`` backed by the ``evt_track`` simulator, so record and rollout run here.

Observation: the ``front`` camera (H, W, 3) uint8 and the measured base velocity ``x.vel``, ``y.vel``, ``omega.vel``;
action: ``x.vel``, ``y.vel`` (m/s), ``omega.vel`` (rad/s), the schema's names. Nothing else (no catalog): LeRobot's
rollout passes only cameras and ``.pos``/``.vel`` floats, so the policy's preprocessor detects people from pixels.

Each ``send_action`` steps the simulator by one control period. When an episode ends (EVT-Bench's rules), its SR / TR
/ CR go to ``metrics_path`` as one JSON line and the next seed starts; after ``num_episodes`` the robot holds still and
ignores actions. LeRobot's own episodes are wall-clock based: set ``--dataset.episode_time_s`` to
``max_episode_steps / fps`` (and ``--dataset.reset_time_s=0``) to line them up with the simulator's.
"""

from __future__ import annotations

import json
import logging
from functools import cached_property

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_refertrack import schema
from lerobot_refertrack.robot.config_evt_track import EvtTrackRobotConfig
from lerobot_refertrack.robot.link import register_robot, unregister_robot

log = logging.getLogger(__name__)
CAMERA = "front"


class EvtTrackRobot(Robot):
    config_class = EvtTrackRobotConfig
    name = "evt_track_robot"

    def __init__(self, config: EvtTrackRobotConfig) -> None:
        super().__init__(config)
        self.config = config
        self.cameras = {CAMERA: (config.image_size, config.image_size, 3)}  # LeRobot counts cameras with len()
        self.env = None
        self.episode_index = 0  # episodes started so far (the oracle resets when it changes)
        self.finished = False
        self.finals: list[dict] = []
        self._obs: dict | None = None

    @cached_property
    def observation_features(self) -> dict:
        s = self.config.image_size
        return {CAMERA: (s, s, 3), **{name: float for name in schema.STATE_NAMES}}

    @cached_property
    def action_features(self) -> dict:
        return {name: float for name in schema.ACTION_NAMES}

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate in simulation."""

    def configure(self) -> None:
        """Nothing to configure in simulation."""

    def connect(self, calibrate: bool = True) -> None:
        import gymnasium as gym

        import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
        from lerobot_refertrack.sim import GYM_NAMESPACE

        if self.env is not None:
            raise RuntimeError(f"{self} is already connected")
        c = self.config
        self.env = gym.make(
            f"{GYM_NAMESPACE}/{c.split}",
            image_size=c.image_size,
            suite=c.suite,
            phrasing=c.phrasing,
            max_steps=c.max_episode_steps,
            render_mode=None,
            disable_env_checker=True,
        ).unwrapped
        c.metrics_path.parent.mkdir(parents=True, exist_ok=True)
        register_robot(c.link_id, self)
        self._start_episode()

    def _start_episode(self) -> None:
        seed = self.config.seed + self.episode_index
        self._obs, _ = self.env.reset(seed=seed)
        self.episode_index += 1
        log.info("evt_track_robot: episode seed %d of %s: %r", seed, self.config.split, self.env.task_description)

    @property
    def instruction(self) -> str:
        """The current episode's instruction (pass it to LeRobot as --task / --dataset.single_task)."""
        return self.env.task_description

    def get_observation(self) -> dict:
        if self.env is None:
            raise ConnectionError(f"{self} is not connected")
        vel = self._obs["agent_pos"]
        return {CAMERA: self._obs["pixels"]["front"].copy(), **dict(zip(schema.STATE_NAMES, map(float, vel)))}

    def send_action(self, action: dict) -> dict:
        if self.env is None:
            raise ConnectionError(f"{self} is not connected")
        missing = [k for k in schema.ACTION_NAMES if k not in action]
        if missing:
            raise ValueError(
                f"action lacks {missing}; evt_track_robot expects {list(schema.ACTION_NAMES)}, got {list(action)}"
            )
        cmd = np.array([float(action[k]) for k in schema.ACTION_NAMES])
        if self.finished:
            return dict(zip(schema.ACTION_NAMES, [0.0, 0.0, 0.0]))
        self._obs, _, terminated, truncated, info = self.env.step(cmd)
        if terminated or truncated:
            self._finish_episode(info)
        return dict(zip(schema.ACTION_NAMES, cmd.tolist()))

    def _finish_episode(self, info: dict) -> None:
        final = {k: info[k] for k in ("sr", "tr", "cr", "end_reason")}
        final |= {
            "split": self.config.split,
            "seed": self.config.seed + self.episode_index - 1,
            "steps": int(self.env.t),
            "instruction": self.env.task_description,
        }
        self.finals.append(final)
        with open(self.config.metrics_path, "a") as f:
            f.write(json.dumps(final) + "\n")
        log.info("evt_track_robot: episode done: %s", final)
        if self.episode_index < self.config.num_episodes:
            self._start_episode()
        else:
            self.finished = True

    def disconnect(self) -> None:
        if self.env is None:
            return
        if not self.finished and self.env.t > 0:  # cut by LeRobot's clock: no SR / CR, the TR so far
            line = {"sr": None, "tr": self.env.follow_steps / self.env.t, "cr": None, "end_reason": "interrupted"}
            line |= {"split": self.config.split, "seed": self.config.seed + self.episode_index - 1}
            line |= {"steps": int(self.env.t), "instruction": self.env.task_description}
            with open(self.config.metrics_path, "a") as f:
                f.write(json.dumps(line) + "\n")
        unregister_robot(self.config.link_id, self)
        self.env.close()
        self.env = None


def episode_instruction(split: str, seed: int, suite: str | None = "val", phrasing: str = "train") -> str:
    """The instruction of the episode ``evt_track_robot`` plays for ``seed`` (for LeRobot's --task / single_task)."""
    from lerobot_refertrack.sim.episodes import EpisodeConfig, load_suite, sample_episode
    from lerobot_refertrack.sim.humans import HumanConfig
    from lerobot_refertrack.sim.scene import SceneConfig

    ep_seed = int(seed)
    if suite:
        eps = load_suite(split, suite)["episodes"]
        ep_seed = int(eps[ep_seed % len(eps)]["seed"])
    return sample_episode(split, ep_seed, EpisodeConfig(), SceneConfig(), HumanConfig()).instructions[phrasing]
