"""lerobot-refertrack: ReferTrack as a LeRobot policy plugin, with the evt_track simulator.

Importing this package registers everything with LeRobot: the ``refertrack`` policy config (with its modeling and
processor steps), the ``evt_track`` env config, and the simulated ``evt_track_robot`` Robot and ``evt_track_oracle``
Teleoperator configs.
"""

__version__ = "0.1.0"

from lerobot_refertrack import policy  # noqa: E402,F401  (registers the refertrack policy and processor steps)
from lerobot_refertrack import robot as _robot  # noqa: E402,F401  (registers evt_track_robot and evt_track_oracle)
from lerobot_refertrack.sim import config as _sim_config  # noqa: E402,F401  (registers the evt_track env)
