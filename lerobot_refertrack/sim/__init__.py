"""The ``evt_track`` simulator: MuJoCo person following with the EVT-Bench protocol (no torch in this room).

Importing it registers the gym ids ``gym_evt_track/STT``, ``gym_evt_track/DT`` and ``gym_evt_track/AT``
(``gym.make(id, image_size=128, ...)``; see ``sim/env.py`` for the arguments and ``sim/state.py`` for the state API).
"""

import gymnasium as gym

import lerobot_refertrack.sim._gl  # noqa: F401  (MUJOCO_GL before any mujoco import)

GYM_NAMESPACE = "gym_evt_track"

for _split in ("STT", "DT", "AT"):
    _id = f"{GYM_NAMESPACE}/{_split}"
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="lerobot_refertrack.sim.env:EvtTrackEnv", kwargs={"task": _split})
