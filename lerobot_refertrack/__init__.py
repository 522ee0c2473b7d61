"""lerobot-refertrack: ReferTrack as a LeRobot policy plugin, with the evt_track simulator.

Importing this package registers everything with LeRobot: the ``refertrack`` policy config (with its modeling and
processor steps), the ``evt_track`` env config, and the simulated ``evt_track_robot`` Robot and ``evt_track_oracle``
Teleoperator configs. It also gives LeRobot 0.6's training loader faster delta-window reads (``data/row_queries.py``).
"""

__version__ = "0.1.0"

from lerobot_refertrack import policy  # noqa: E402,F401  (registers the refertrack policy and processor steps)
from lerobot_refertrack import robot as _robot  # noqa: E402,F401  (registers evt_track_robot and evt_track_oracle)
from lerobot_refertrack.data import row_queries as _row_queries  # noqa: E402
from lerobot_refertrack.sim import config as _sim_config  # noqa: E402,F401  (registers the evt_track env)

_row_queries.install()  # LeRobot 0.6's delta-window reads through column views (huggingface/lerobot#2895)
