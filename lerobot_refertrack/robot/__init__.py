"""LeRobot devices backed by the simulator: ``evt_track_robot`` (a Robot) and ``evt_track_oracle`` (a Teleoperator).

Importing this package registers both configs. LeRobot finds the device classes here by name
(``make_device_from_device_class``: ``EvtTrackRobotConfig`` -> ``EvtTrackRobot``).
"""

from lerobot_refertrack.robot.config_evt_track import EvtTrackOracleConfig, EvtTrackRobotConfig
from lerobot_refertrack.robot.evt_track_robot import EvtTrackRobot, episode_instruction
from lerobot_refertrack.robot.oracle_teleop import EvtTrackOracle

__all__ = ["EvtTrackOracle", "EvtTrackOracleConfig", "EvtTrackRobot", "EvtTrackRobotConfig", "episode_instruction"]
