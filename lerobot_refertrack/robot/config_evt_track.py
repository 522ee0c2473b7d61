"""LeRobot configs of the simulated robot and its oracle teleoperator (registered on import, found with no flag).

``--robot.type=evt_track_robot`` and ``--teleop.type=evt_track_oracle``. LeRobot builds the device of an unknown
type with ``make_device_from_device_class``: ``EvtTrackRobotConfig`` -> ``EvtTrackRobot`` in this package.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig

SIM_LINK_ID = "evt_track"  # the default id that pairs a simulated robot with its oracle teleoperator


@RobotConfig.register_subclass("evt_track_robot")
@dataclass(kw_only=True)
class EvtTrackRobotConfig(RobotConfig):
    split: str = "DT"  # evt_track split: STT, DT or AT
    suite: str | None = "val"  # packaged episode suite; None = seed-sampled training episodes
    seed: int = 0  # first episode's reset seed (suite episode seed % 100)
    num_episodes: int = 1  # simulator episodes back to back; afterwards the robot holds still
    max_episode_steps: int = 300  # step cap of one episode (EVT-Bench: 300)
    image_size: int = 128  # square front camera (px)
    phrasing: str = "train"  # instruction phrasing set: train or heldout
    metrics_path: Path = Path("outputs/evt_track_robot/episodes.jsonl")  # one JSON line of SR / TR / CR per episode
    link_id: str = SIM_LINK_ID  # the oracle teleoperator with the same link_id drives this robot

    def __post_init__(self) -> None:
        super().__post_init__()
        from lerobot_refertrack.sim.env import MIN_IMAGE_SIZE
        from lerobot_refertrack.sim.episodes import SPLITS

        if self.split not in SPLITS:
            raise ValueError(f"--robot.split={self.split!r}; expected one of {SPLITS}")
        if self.num_episodes < 1 or self.max_episode_steps < 1:
            raise ValueError(
                f"--robot.num_episodes and --robot.max_episode_steps must be >= 1, got {self.num_episodes} and "
                f"{self.max_episode_steps}"
            )
        if self.image_size < MIN_IMAGE_SIZE:
            raise ValueError(f"--robot.image_size={self.image_size}; expected >= {MIN_IMAGE_SIZE}")
        if self.phrasing not in ("train", "heldout"):
            raise ValueError(f"--robot.phrasing={self.phrasing!r}; expected 'train' or 'heldout'")


@TeleoperatorConfig.register_subclass("evt_track_oracle")
@dataclass(kw_only=True)
class EvtTrackOracleConfig(TeleoperatorConfig):
    link_id: str = SIM_LINK_ID  # drives the connected evt_track_robot with this link_id
