"""lerobot-refertrack: ReferTrack as a LeRobot policy plugin, with the evt_track simulator.

Importing this package registers everything with LeRobot: the ``refertrack`` policy config, the ``evt_track`` env
config, and the simulated robot/teleoperator configs. Each registration lives in its own room and is imported here.
"""

import importlib

__version__ = "0.1.0"

# Each room registers itself on import. A room that is not there yet is skipped, so that the rooms can land separately.
for _mod in ("lerobot_refertrack.policy", "lerobot_refertrack.sim.config", "lerobot_refertrack.robot"):
    try:
        importlib.import_module(_mod)
    except ModuleNotFoundError as _err:  # pragma: no cover - only while a room is missing
        if _err.name is None or not _mod.startswith(_err.name):
            raise
