"""Baselines evaluated by the same loop as the policy (``refertrack-bench eval``): zero action (the floor), a
central-box servo, IBVS (``ibvs.py``) and the oracle expert (the ceiling); ``servo_stall`` and ``ibvs_stall`` are the
two followers with the stall recovery of ``stall.py``, ``ibvs_steer`` IBVS with the free-space steering of ``avoid.py``
on the simulator's true scan (the control for a checkpoint's ``@steer_free_space=ground_truth``), ``ibvs_floor`` the
same on the camera's floor scan (``perception/floor.py``; the control for ``@steer_free_space=floor``), and
``ibvs_floor_hold`` with the held turn in place (``SteerConfig.hold_turn``; the control for ``@steer_hold_turn=true``).

Each is a per-episode controller on one ``evt_track`` env, through the env's public seams only: its observation (the
catalog) and ``env.unwrapped.sim_state()`` (the oracle every step; IBVS only for the target's first-frame box)::

    ctrl = make_baseline("ibvs")
    ctrl.reset(obs, env)                 # at every episode start
    action, slot = ctrl.act(obs, env)    # (3,) float32 [vx, vy, wz]; the catalog row followed (K: none; None: n/a)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lerobot_refertrack.avoid import HeldSteering, SteerConfig
from lerobot_refertrack.baselines.ibvs import IBVSConfig, IBVSFollower, ibvs_command, iou
from lerobot_refertrack.perception.floor import FloorScan, FloorScanConfig
from lerobot_refertrack.stall import StallRecovery, StallRecoveryConfig

MATCH_IOU = 0.5  # a catalog row is the target's when it overlaps the target's ground-truth box at least this much


def catalog_of(obs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (K, 4), valid (K,), track_id (K,)) of one env observation."""
    return (
        np.asarray(obs["catalog.boxes"], dtype=np.float64).reshape(-1, 4),
        np.asarray(obs["catalog.valid"]),
        np.asarray(obs["catalog.track_id"]).astype(np.int64),
    )


def gt_target_box(state) -> np.ndarray | None:
    """The target's ground-truth box (normalized xyxy) in the frame of ``state`` (a ``SimState``), or None."""
    det = state.detections
    k = det.target_index
    if k is None:
        return None
    w, h = det.image_wh
    return np.asarray(det.boxes_px[k], dtype=np.float64) / np.array([w, h, w, h], dtype=np.float64)


def gt_person_boxes(state) -> list[tuple[bool, np.ndarray]]:
    """(is_target, normalized box) of every visible person of the frame of ``state``."""
    det = state.detections
    w, h = det.image_wh
    scale = np.array([w, h, w, h], dtype=np.float64)
    return [(bool(t), np.asarray(b, dtype=np.float64) / scale) for b, t in zip(det.boxes_px, det.is_target)]


def slot_identity(box: np.ndarray, state, min_iou: float = MATCH_IOU) -> str:
    """Who a catalog box is: ``"target"``, ``"distractor"`` or ``"none"`` (no visible person overlaps it enough)."""
    best, who = min_iou, "none"
    for is_target, gt in gt_person_boxes(state):
        v = iou(box, gt)
        if v >= best:
            best, who = v, "target" if is_target else "distractor"
    return who


def gt_target_slot(obs: dict, state, min_iou: float = MATCH_IOU) -> int:
    """The catalog row of ``obs`` that is the target (best IoU with its ground-truth box), or K."""
    boxes, valid, _ = catalog_of(obs)
    tgt = gt_target_box(state)
    best, slot = min_iou, len(valid)
    if tgt is None:
        return slot
    for k in np.flatnonzero(valid > 0):
        v = iou(boxes[k], tgt)
        if v >= best:
            best, slot = v, int(k)
    return slot


class ZeroAction:
    """The floor: never moves."""

    def reset(self, obs: dict, env) -> None:
        pass

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        return np.zeros(3, dtype=np.float32), None


class CentralServo:
    """Servos (the IBVS law) on whichever box is most central this frame: position, no identity."""

    def __init__(self, config: IBVSConfig | None = None) -> None:
        self.config = config or IBVSConfig()

    def reset(self, obs: dict, env) -> None:
        pass

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        boxes, valid, _ = catalog_of(obs)
        rows = np.flatnonzero(valid > 0)
        rows = rows[boxes[rows, 3] > boxes[rows, 1]]
        if rows.size == 0:
            return np.zeros(3, dtype=np.float32), len(valid)
        u = 0.5 * (boxes[rows, 0] + boxes[rows, 2])
        k = int(rows[np.argmin(np.abs(u - 0.5))])
        return ibvs_command(boxes[k], self.config), k


class IBVS:
    """IBVS given the target's first-frame box (ground truth, as classical trackers are), then its track id."""

    def __init__(self, config: IBVSConfig | None = None) -> None:
        self.follower = IBVSFollower(config)

    def reset(self, obs: dict, env) -> None:
        self.follower.reset(gt_target_box(env.unwrapped.sim_state()), *catalog_of(obs))

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        return self.follower.act(*catalog_of(obs))


class Oracle:
    """The ceiling: the oracle expert on the simulator state; it "refers" to the target's row by definition."""

    def __init__(self) -> None:
        from lerobot_refertrack.expert.oracle import OracleExpert

        self.expert = OracleExpert()

    def reset(self, obs: dict, env) -> None:
        self.expert.reset()

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        state = env.unwrapped.sim_state()
        return self.expert.act(state), gt_target_slot(obs, state)


class WithStallRecovery:
    """A baseline whose commands pass through the policy's stall recovery (``stall.py``, its defaults): the same
    back-out out of walls and furniture that ``@stall_backout_steps=4`` gives a checkpoint, so the two compare."""

    def __init__(self, inner: object, config: StallRecoveryConfig | None = None) -> None:
        self.inner = inner
        self.guard = StallRecovery(config or StallRecoveryConfig(), batch_size=1)

    def reset(self, obs: dict, env) -> None:
        self.inner.reset(obs, env)
        self.guard.reset()

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        cmd, slot = self.inner.act(obs, env)
        measured = np.asarray(obs["agent_pos"], dtype=np.float64).reshape(1, 3)  # the env's measured [vx, vy, wz]
        return self.guard(np.asarray(cmd).reshape(1, 3), measured)[0].astype(np.float32), slot


class WithSteering:
    """A baseline whose commands pass through the policy's free-space steering (``avoid.py``, its defaults) on the
    simulator's true scan of the frame (``sim/free_space.py``): what ``@steer_free_space=ground_truth`` gives a
    checkpoint, so the two compare; with ``floor``, on the floor scan of the camera frame (``perception/floor.py``),
    as ``@steer_free_space=floor``."""

    def __init__(self, inner: object, config: SteerConfig | None = None, floor: FloorScanConfig | None = None) -> None:
        self.inner = inner
        self.config = config or SteerConfig()
        self.steering = HeldSteering(self.config, batch_size=1)
        self.floor = None if floor is None else FloorScan(floor)

    def reset(self, obs: dict, env) -> None:
        self.inner.reset(obs, env)
        self.steering.reset()
        if self.floor is not None:
            self.floor.reset()

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        from lerobot_refertrack.sim.free_space import free_space

        cmd, slot = self.inner.act(obs, env)
        u = env.unwrapped
        if self.floor is None:
            scan = free_space(u.sim_state(), u.free_space_config)[None]  # (1, F) metres
        else:
            frame = np.asarray(obs["pixels"]["front"], dtype=np.float32).transpose(2, 0, 1)[None] / 255.0
            scan = self.floor(frame, obs["catalog.boxes"][None], obs["catalog.valid"][None])  # (1, F) metres
        sent, _ = self.steering(np.asarray(cmd).reshape(1, 3), scan, u.free_space_config.bearings())
        return sent[0].astype(np.float32), slot


BASELINES: dict[str, Callable[[], object]] = {
    "zero": ZeroAction,
    "servo": CentralServo,
    "ibvs": IBVS,
    "oracle": Oracle,
    "servo_stall": lambda: WithStallRecovery(CentralServo()),
    "ibvs_stall": lambda: WithStallRecovery(IBVS()),
    "ibvs_steer": lambda: WithSteering(IBVS()),
    "ibvs_floor": lambda: WithSteering(IBVS(), floor=FloorScanConfig()),
    "ibvs_floor_hold": lambda: WithSteering(IBVS(), SteerConfig(hold_turn=True), floor=FloorScanConfig()),
}


def make_baseline(name: str):
    """A fresh controller of the baseline ``name`` (one of ``BASELINES``)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; expected one of {sorted(BASELINES)}")
    return BASELINES[name]()
