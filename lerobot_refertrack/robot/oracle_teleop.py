"""``EvtTrackOracle``: the oracle expert as a LeRobot ``Teleoperator``, driving the linked ``evt_track_robot``.

It reads the simulator's privileged state (``sim_state()``) of the robot with the same ``link_id`` and returns the
expert's command under the robot's action names, so ``lerobot-record`` records expert demonstrations through
LeRobot's own loop. The expert restarts whenever the robot starts a new episode.
"""

from __future__ import annotations

from functools import cached_property

from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_refertrack import schema
from lerobot_refertrack.robot.config_evt_track import EvtTrackOracleConfig
from lerobot_refertrack.robot.link import linked_robot


class EvtTrackOracle(Teleoperator):
    config_class = EvtTrackOracleConfig
    name = "evt_track_oracle"

    def __init__(self, config: EvtTrackOracleConfig) -> None:
        super().__init__(config)
        self.config = config
        self.expert = None
        self._episode = -1

    @cached_property
    def action_features(self) -> dict:
        return {name: float for name in schema.ACTION_NAMES}

    @cached_property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self.expert is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate."""

    def configure(self) -> None:
        """Nothing to configure."""

    def connect(self, calibrate: bool = True) -> None:
        from lerobot_refertrack.expert.oracle import OracleExpert

        self.expert = OracleExpert()

    def get_action(self) -> dict:
        if self.expert is None:
            raise ConnectionError(f"{self} is not connected")
        robot = linked_robot(self.config.link_id)
        if robot.episode_index != self._episode:
            self.expert.reset()
            self._episode = robot.episode_index
        if robot.finished:
            return dict.fromkeys(schema.ACTION_NAMES, 0.0)
        cmd = self.expert.act(robot.env.sim_state())
        return dict(zip(schema.ACTION_NAMES, map(float, cmd), strict=True))

    def send_feedback(self, feedback: dict) -> None:
        """The oracle takes no feedback."""

    def disconnect(self) -> None:
        self.expert = None
