"""``--env.type=evt_track``: the LeRobot ``EnvConfig`` of the simulator (features, features map, vector envs).

``lerobot-eval --env.type=evt_track --env.task=DT --env.image_size=128 --eval.batch_size=2 --eval.n_episodes=100
--seed=0`` evaluates on the packaged val suite of DT: the reset seed ``s`` of a sub-env selects suite episode
``s % len(suite)``, so ``--seed=0`` with ``n_episodes`` = the suite size runs every episode once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import FreezeAfterEpisodeEnd

from lerobot_refertrack import schema
from lerobot_refertrack.sim import GYM_NAMESPACE
from lerobot_refertrack.sim.env import MIN_IMAGE_SIZE
from lerobot_refertrack.sim.episodes import SPLITS
from lerobot_refertrack.sim.wrappers import FinalInfoRecorder


@EnvConfig.register_subclass("evt_track")
@dataclass
class EvtTrackEnvConfig(EnvConfig):
    task: str | None = "DT"  # the split: STT, DT or AT
    fps: int = 10  # control rate (EVT-Bench: 10 Hz)
    image_size: int = 384  # square camera side in pixels (EVT-Bench: 384; the CPU setups use 128)
    num_slots: int = 20  # K, catalog rows (the paper's code: 20)
    # "sim" (the noisy detector + ByteTrack ids the data is collected with), "gt" (occlusion-aware ground truth: say
    # so beside any result) or "module:attr"
    detector: str = "sim"
    suite: str | None = "val"  # packaged episode suite (sim/suites/{suite}_{task}.json); None = seed-sampled
    phrasing: str = "train"  # instruction phrasing set: "train" or "heldout"
    episode_length: int = 300  # step cap (EVT-Bench: 300)
    render_mode: str = "rgb_array"  # render() gives the camera beside the top-down map
    # True adds the target's catalog box ("target.box" -> observation.target.box; zeros when it is not in the
    # catalog) for the ablation "TVBI from ground-truth boxes" (--policy.tvbi_boxes=ground_truth). Off: the
    # observation, its space and every number stay as they were.
    expose_target_box: bool = False
    # True adds the free-space scan ("free_space" -> observation.free_space, the dataset's label, sim/free_space.py)
    # for the policy's free-space steering on the true scan (--policy.steer_free_space=ground_truth). Off: as above.
    expose_free_space: bool = False
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            "action": schema.ACTION_KEY,
            "agent_pos": schema.STATE_KEY,
            "pixels/front": schema.IMAGE_KEY,
            "catalog.boxes": schema.CATALOG_BOXES_KEY,
            "catalog.valid": schema.CATALOG_VALID_KEY,
            "catalog.track_id": schema.CATALOG_TRACK_ID_KEY,
        }
    )

    freeze_after_end: bool = True  # replay a finished sub-env's last step instead of simulating a discarded episode

    def __post_init__(self) -> None:
        if self.task not in SPLITS:
            raise ValueError(f"unknown evt_track split --env.task={self.task!r}; expected one of {SPLITS}")
        if self.image_size < MIN_IMAGE_SIZE:
            raise ValueError(
                f"--env.image_size={self.image_size} is too small to see anyone; expected >= {MIN_IMAGE_SIZE}"
            )
        if self.num_slots < 1:
            raise ValueError(f"--env.num_slots must be >= 1, got {self.num_slots}")
        if self.phrasing not in ("train", "heldout"):
            raise ValueError(f"unknown --env.phrasing={self.phrasing!r}; expected 'train' or 'heldout'")
        if self.detector not in ("gt", "sim") and ":" not in self.detector:
            raise ValueError(f"unknown --env.detector={self.detector!r}; expected 'gt', 'sim' or 'module:attr'")
        K, S = self.num_slots, self.image_size
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(3,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(3,)),
            "pixels/front": PolicyFeature(type=FeatureType.VISUAL, shape=(S, S, 3)),
            "catalog.boxes": PolicyFeature(type=FeatureType.STATE, shape=(K, 4)),
            "catalog.valid": PolicyFeature(type=FeatureType.STATE, shape=(K,)),
            "catalog.track_id": PolicyFeature(type=FeatureType.STATE, shape=(K,)),
        }
        if self.expose_target_box:
            self.features["target.box"] = PolicyFeature(type=FeatureType.STATE, shape=(4,))
            self.features_map["target.box"] = schema.TARGET_BOX_KEY
        if self.expose_free_space:
            self.features["free_space"] = PolicyFeature(type=FeatureType.STATE, shape=(schema.FREE_SPACE_COLUMNS,))
            self.features_map["free_space"] = schema.FREE_SPACE_KEY

    @property
    def package_name(self) -> str:
        return GYM_NAMESPACE

    @property
    def gym_kwargs(self) -> dict:
        return {
            "image_size": self.image_size,
            "num_slots": self.num_slots,
            "detector": self.detector,
            "suite": self.suite,
            "phrasing": self.phrasing,
            "max_steps": self.episode_length,
            "render_mode": self.render_mode,
            "expose_target_box": self.expose_target_box,
            "expose_free_space": self.expose_free_space,
        }

    def make_one(self) -> gym.Env:
        """One sub-env: the registered env, its final infos recorded, frozen after its episode ends."""
        env = FinalInfoRecorder(gym.make(self.gym_id, disable_env_checker=self.disable_env_checker, **self.gym_kwargs))
        return FreezeAfterEpisodeEnd(env) if self.freeze_after_end else env

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{"evt_track": {0: VectorEnv}}`` of ``n_envs`` sub-envs, auto-reset in the same step (as LeRobot's eval)."""
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        fns = [self.make_one for _ in range(n_envs)]
        mode = gym.vector.AutoresetMode.SAME_STEP
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context="forkserver")
        else:
            vec = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
        return {self.type: {0: vec}}
