"""Pairs a simulated robot with its oracle teleoperator: LeRobot builds the two separately, from separate configs.

The robot registers itself under its ``link_id`` on ``connect()``; the teleoperator looks it up on every
``get_action()``, so the oracle always reads the state of the simulator it drives.
"""

from __future__ import annotations

_ROBOTS: dict[str, object] = {}


def register_robot(link_id: str, robot: object) -> None:
    other = _ROBOTS.get(link_id)
    if other is not None and other is not robot:
        raise RuntimeError(f"another evt_track_robot is already connected with link_id={link_id!r}")
    _ROBOTS[link_id] = robot


def unregister_robot(link_id: str, robot: object) -> None:
    if _ROBOTS.get(link_id) is robot:
        del _ROBOTS[link_id]


def linked_robot(link_id: str):
    robot = _ROBOTS.get(link_id)
    if robot is None:
        raise ConnectionError(
            f"no evt_track_robot is connected with link_id={link_id!r}: the oracle teleoperator drives the simulated "
            "robot of the same process (--robot.type=evt_track_robot)"
        )
    return robot
