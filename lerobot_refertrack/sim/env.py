"""``EvtTrackEnv``: the gymnasium env of the ``evt_track`` person-following simulator, with the EVT-Bench protocol.

Observation (a ``Dict`` space; LeRobot's ``preprocess_observation`` maps it onto the schema keys):
- ``pixels/front``: (H, W, 3) uint8 forward camera, hfov 90 -> ``observation.images.front``;
- ``agent_pos``: (3,) float32 measured body velocity ``[vx, vy, wz]`` -> ``observation.state``;
- ``catalog.boxes`` (K, 4) float32, ``catalog.valid`` (K,) float32, ``catalog.track_id`` (K,) int64 ->
  ``observation.catalog.*`` (LeRobot casts them to float32 on the way);
- ``target.box`` (4,) float32, only with ``expose_target_box=True`` (off by default) -> ``observation.target.box``:
  the target's row of this frame's catalog (normalized like it), zeros when the detector missed the target or it fell
  out of the top K, labelled as the data collector labels it (``perception.catalog.labeled_catalog`` on the
  detector's ground-truth sources). For the ablation "TVBI from ground-truth boxes" (``RefertrackConfig.tvbi_boxes``).
- ``free_space`` (F,) float32, only with ``expose_free_space=True`` (off by default) -> ``observation.free_space``: the
  dataset's label (``sim/free_space.py``, metres of free floor per image column), for the policy's free-space steering
  on the true scan (``RefertrackConfig.steer_free_space="ground_truth"``, a diagnostic).
The instruction is ``env.task_description`` (also ``env.task``).

Action: ``[vx, vy, wz]`` in m/s, m/s, rad/s, body frame, at 10 Hz. A non-finite action raises ``ValueError``; values
beyond the limits are clipped (``info["action_clipped"]`` counts the clipped components this episode), and the
measured velocity then follows the command under the acceleration limits (backward as fast as forward). The robot
does not enter walls or furniture (nor people, with ``SimConfig.robot_blocked_by_people``): a blocked move slides along
one axis or stays (``info["blocked"]``). People move as ``sim/humans.py`` says: the target never waits for the robot.

``info`` every step: ``following``, ``collision`` (within 0.5 m of the target), ``distance``, ``target_visible_px``,
``lost_counter``, ``blocked``, ``action_clipped``, ``is_success`` (False until the end). On the last step it also
holds ``sr``, ``tr``, ``cr`` (floats 0/1, fractions) and ``end_reason``.

Reward: 1.0 on a following step, else 0.0 (LeRobot's sum of rewards is then the followed-step count).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np

from lerobot_refertrack.perception.catalog import build_catalog, labeled_catalog
from lerobot_refertrack.sim import metrics as M
from lerobot_refertrack.sim.episodes import (
    EpisodeConfig,
    EpisodeSpec,
    check_split,
    load_suite,
    sample_episode,
)
from lerobot_refertrack.sim.free_space import FreeSpaceConfig, free_space
from lerobot_refertrack.sim.humans import Human, HumanConfig, body_geometry
from lerobot_refertrack.sim.scene import SceneConfig, wrap_angle
from lerobot_refertrack.sim.state import Detections, HumanState, RobotLimits, RobotState, SimState
from lerobot_refertrack.sim.topdown import draw_topdown
from lerobot_refertrack.sim.world import World

Detector = Callable[[np.ndarray, np.ndarray, np.ndarray, np.random.Generator], tuple[np.ndarray, np.ndarray]]
MIN_IMAGE_SIZE = 64  # below this a person at 3 m is a few pixels: too small to see anyone


@dataclass(frozen=True)
class SimConfig:
    dt: float = 0.1  # seconds per step (10 Hz)
    # EVT-Bench's robot moves 0.375 m per 0.1 s step forward or back (3.75 m/s, derived in docs/REFERTRACK.md,
    # "EVT-Bench's motion and expert, from its code") and turns 0.157 rad per step (1.57 rad/s). Our earlier 1.5 m/s
    # cap let a 1.32 m/s target outrun the oracle round doors and corners (DT oracle SR 60 -> 85 on the first 20 val
    # episodes, 63 -> 72 on all 100).
    max_vx: float = 3.75  # m/s forward speed limit (EVT-Bench: 0.375 m per step)
    min_vx: float = -3.75  # m/s backward speed limit (EVT-Bench: backward as fast as forward)
    max_vy: float = 0.5  # m/s lateral speed limit (either side; EVT-Bench: 0.25 m sideways per step; the oracle
    # strafes only near the route end and while backing up)
    max_wz: float = 1.57  # rad/s yaw-rate limit (either side; EVT-Bench: 0.157 rad per step)
    # Ours, on purpose: an acceleration limit (EVT-Bench has none), so that a policy's velocity is that of a base with
    # mass; 10 m/s^2 reaches EVT-Bench's 3.75 m/s in 4 steps (oracle SR on the first 20 DT val episodes at 2.5 m/s:
    # 50 with 2 m/s^2, 65 with 5, 80 with 10).
    max_acc: tuple[float, float, float] = (10.0, 10.0, 20.0)  # m/s^2, m/s^2, rad/s^2 acceleration limits
    # As EVT-Bench: only walls and furniture block the robot, people do not (and people never avoid the robot).
    # True makes distractors block it (a person walking into the robot still never pins it).
    robot_blocked_by_people: bool = False
    camera_height_m: float = 1.2  # camera above the floor
    hfov_deg: float = 90.0  # square camera, so also the vertical fov
    max_humans: int = 8  # the target plus at most 7 distractors
    gt_min_visible_frac: float = 0.001  # the GT detector reports persons with more visible pixels than this share
    metrics: M.MetricConfig = field(default_factory=M.MetricConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    humans: HumanConfig = field(default_factory=HumanConfig)


def gt_detector(gt_boxes_px: np.ndarray, gt_ids: np.ndarray, visible_px: np.ndarray, rng: np.random.Generator):
    """The ground-truth detector: every visible person, its person id as track id."""
    return gt_boxes_px, gt_ids


DETECTOR_ALIASES = {"sim": "lerobot_refertrack.perception.sim_detector:SimDetector"}  # the noisy detector + ByteTrack


def resolve_detector(detector: str | Detector) -> Detector:
    """``"gt"``, ``"sim"``, a callable, or ``"module:attr"``; a class or a factory without required args is called once.

    The result is called as ``detector(gt_boxes_px, gt_ids, visible_px, rng) -> (boxes_px, track_ids)`` every step,
    and its ``reset()`` (when it has one) at every episode start.
    """
    if isinstance(detector, str):
        if detector == "gt":
            return gt_detector
        detector = DETECTOR_ALIASES.get(detector, detector)
        if ":" not in detector:
            raise ValueError(f"unknown detector {detector!r}; expected 'gt', 'sim', a callable, or 'module:attr'")
        mod, attr = detector.split(":", 1)
        obj = getattr(importlib.import_module(mod), attr)
        if isinstance(obj, type):
            obj = obj()
        else:
            params = inspect.signature(obj).parameters.values()
            if not any(p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params):
                obj = obj()
        detector = obj
    if not callable(detector):
        raise ValueError(f"detector must be callable, got {type(detector).__name__}")
    return detector


class EvtTrackEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str = "DT",
        image_size: int = 384,
        num_slots: int = 20,
        detector: str | Detector = "gt",
        suite: str | None = None,
        phrasing: str = "train",
        render_mode: str | None = "rgb_array",
        max_steps: int | None = None,
        config: SimConfig | None = None,
        expose_target_box: bool = False,
        expose_free_space: bool = False,
    ) -> None:
        super().__init__()
        self.split = check_split(task)
        if int(image_size) < MIN_IMAGE_SIZE:
            raise ValueError(f"image_size {image_size} is too small to see anyone; expected >= {MIN_IMAGE_SIZE} px")
        if num_slots < 1:
            raise ValueError(f"num_slots must be >= 1, got {num_slots}")
        if phrasing not in ("train", "heldout"):
            raise ValueError(f"unknown phrasing {phrasing!r}; expected 'train' or 'heldout'")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; expected 'rgb_array' or None")
        self.cfg = config or SimConfig()
        if max_steps is not None and max_steps != self.cfg.metrics.max_steps:
            self.cfg = replace(self.cfg, metrics=replace(self.cfg.metrics, max_steps=int(max_steps)))
        self.image_size, self.num_slots, self.phrasing, self.render_mode = (
            int(image_size),
            num_slots,
            phrasing,
            render_mode,
        )
        self.detector = resolve_detector(detector)
        self.expose_target_box = bool(expose_target_box)
        if self.expose_target_box and self.detector is not gt_detector and not hasattr(self.detector, "last_sources"):
            raise ValueError(
                f"expose_target_box needs a detector that reports the ground-truth person behind each box ('gt', or "
                f"one with a last_sources attribute as 'sim' has), got {detector!r}"
            )
        self.expose_free_space = bool(expose_free_space)
        self.free_space_config = FreeSpaceConfig(hfov_deg=self.cfg.hfov_deg)
        if hasattr(self.detector, "set_image_size"):  # a detector model whose thresholds scale with the frame
            self.detector.set_image_size(int(image_size), int(image_size))
        self.suite = load_suite(self.split, suite) if suite else None
        self._max_episode_steps = self.cfg.metrics.max_steps
        H = W = self.image_size
        K = num_slots
        c = self.cfg
        self.action_low = np.array([c.min_vx, -c.max_vy, -c.max_wz], dtype=np.float32)
        self.action_high = np.array([c.max_vx, c.max_vy, c.max_wz], dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Dict({"front": gym.spaces.Box(0, 255, (H, W, 3), np.uint8)}),
                "agent_pos": gym.spaces.Box(self.action_low, self.action_high, (3,), np.float32),
                "catalog.boxes": gym.spaces.Box(0.0, 1.0, (K, 4), np.float32),
                "catalog.valid": gym.spaces.Box(0.0, 1.0, (K,), np.float32),
                "catalog.track_id": gym.spaces.Box(-1, np.iinfo(np.int32).max, (K,), np.int64),
            }
        )
        if self.expose_target_box:
            self.observation_space["target.box"] = gym.spaces.Box(0.0, 1.0, (4,), np.float32)
        if self.expose_free_space:
            F, top = self.free_space_config.columns, self.free_space_config.max_range_m
            self.observation_space["free_space"] = gym.spaces.Box(0.0, top, (F,), np.float32)
        self.action_space = gym.spaces.Box(self.action_low, self.action_high, (3,), np.float32)
        self.limits = RobotLimits(
            max_velocity=self.action_high.astype(np.float64), min_vx=c.min_vx, max_acceleration=np.array(c.max_acc)
        )
        self.world = World(self.image_size, c.max_humans, c.scene, c.camera_height_m, c.hfov_deg)
        self.lo_px, self.hi_px = M.visible_px_bounds(W, H, c.metrics)
        self.min_gt_px = max(1, int(round(c.gt_min_visible_frac * W * H)))
        self.episode: EpisodeSpec | None = None
        self._suite_cursor = 0
        self.task_description = ""
        self.task = ""

    # -- gym API ----------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # A suite runs its episodes in order from the last seeded reset: reset(seed=s) is episode s, the unseeded
        # resets after it s+1, s+2, ... (so reset(seed=s) then reset() is deterministic, as gymnasium requires).
        if seed is None:
            ep_seed = int(self.np_random.integers(0, 2**31 - 1))
            if self.suite is not None:
                ep_seed = self._suite_cursor
        else:
            ep_seed = int(seed)
        if self.suite is not None:
            self._suite_cursor = ep_seed + 1
        if self.suite is not None:
            eps = self.suite["episodes"]
            entry = eps[ep_seed % len(eps)]
            ep_seed = int(entry["seed"])
        self.episode = ep = sample_episode(self.split, ep_seed, self.cfg.episode, self.cfg.scene, self.cfg.humans)
        self.task_description = self.task = ep.instructions[self.phrasing]
        self._det_rng = np.random.default_rng([ep_seed, 11])
        self._motion_rng = np.random.default_rng([ep_seed, 17])  # the people's per-step speeds
        if hasattr(self.detector, "reset"):
            self.detector.reset()
        w = self.world
        w.load_scene(ep.scene, np.random.default_rng([ep_seed, 13]))
        self.humans: list[Human] = []
        for slot in range(w.max_humans):
            if slot < len(ep.humans):
                h = ep.humans[slot]
                geom = body_geometry(h.attributes, h.skin, h.hair, h.accessory)
                w.dress(slot, h.id, geom)
                self.humans.append(
                    Human(h.id, h.attributes, h.route, h.speed, list(h.pauses), h.is_target, geom, self.cfg.humans)
                )
            else:
                w.hide(slot)
        self.robot_xy = np.array(ep.robot_xy, dtype=np.float64)
        self.robot_yaw = float(ep.robot_yaw)
        self.robot_vel = np.zeros(3)
        self.robot_cmd = np.zeros(3)
        self.t = 0
        self.follow_steps = 0
        self.lost_counter = 0
        self.clipped = 0
        self.blocked = False
        self.done = False
        obs = self._observe()
        return obs, self._info(final=None)

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) [vx, vy, wz], got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action {a.tolist()} is not finite (NaN or inf); expected [vx, vy, wz] in m/s, rad/s")
        clipped = np.clip(a, self.action_low, self.action_high)
        self.clipped += int((clipped != a).sum())
        self._move_robot(clipped)
        self._move_humans()
        self.t += 1
        obs = self._observe()
        m = self.cfg.metrics
        tgt = self.humans[0]
        dist = float(np.hypot(*(tgt.position - self.robot_xy)))
        facing = M.is_facing(self.target_px, self.image_size, self.image_size, m)
        following = M.is_following(dist, facing, m)
        collision = M.is_collision(dist, m)
        self.follow_steps += int(following)
        self.lost_counter = M.update_lost_counter(self.lost_counter, dist, following, m)
        route_done = M.route_wait_done(tgt.finished_steps, self.episode.wait_steps)
        reason = M.end_reason(self.t, collision, M.is_lost(self.lost_counter, m), route_done, m)
        self._step_info = dict(following=following, collision=collision, distance=dist, facing=facing)
        final = None
        if reason is not None:
            self.done = True
            final = dict(
                sr=float(M.is_success(reason, dist, facing, following, m)),
                tr=M.tracking_rate(self.follow_steps, self.t),
                cr=float(collision),
                end_reason=reason,
            )
        terminated = reason in ("collision", "lost", "route_end")
        truncated = reason == "max_steps"
        return obs, float(following), terminated, truncated, self._info(final)

    def render(self):
        """The camera frame beside a top-down map (robot, target, distractors), same height: (H, 2H, 3) uint8."""
        if self.episode is None:
            raise RuntimeError("call reset() before render()")
        cam = self.world.rgb.copy()
        top = draw_topdown(self.sim_state(), self.image_size)
        return np.concatenate([cam, top], axis=1)

    def close(self) -> None:
        if getattr(self, "world", None) is not None:
            self.world.close()
            self.world = None

    # -- state API --------------------------------------------------------------------------------------------
    def sim_state(self) -> SimState:
        """A frozen snapshot of the simulator (no pixels) for the expert: see ``sim/state.py``."""
        if self.episode is None:
            raise RuntimeError("call reset() before sim_state()")
        humans = tuple(
            HumanState(
                id=h.id,
                position=h.position.copy(),
                yaw=h.yaw,
                velocity=h.velocity.copy(),
                is_target=h.is_target,
                status=h.status,
                remaining_route=h.remaining_route(),
                attributes=dict(h.attributes),
                radius=self.cfg.humans.radius_m,
                max_speed=h.speed
                * (self.cfg.humans.target_speed_factor if h.is_target else self.cfg.humans.distractor_speed_factor)[1],
            )
            for h in self.humans
        )
        robot = RobotState(self.robot_xy.copy(), self.robot_yaw, self.robot_vel.copy(), self.robot_cmd.copy())
        return SimState(
            dt=self.cfg.dt,
            step=self.t,
            robot=robot,
            limits=self.limits,
            robot_radius=self.cfg.episode.robot_radius_m,
            humans=humans,
            grid=self.episode.scene.grid,
            detections=self.detections,
            split=self.split,
            instruction=self.task_description,
        )

    # -- internals --------------------------------------------------------------------------------------------
    def _move_robot(self, cmd: np.ndarray) -> None:
        dt = self.cfg.dt
        self.robot_cmd = cmd.copy()
        dv = np.clip(cmd - self.robot_vel, -self.limits.max_acceleration * dt, self.limits.max_acceleration * dt)
        vel = self.robot_vel + dv
        yaw_mid = self.robot_yaw + 0.5 * vel[2] * dt
        c, s = np.cos(yaw_mid), np.sin(yaw_mid)
        step = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]]) * dt
        self.blocked = False
        new = self.robot_xy + step
        if not self._free(new):
            self.blocked = True
            for alt in (self.robot_xy + np.array([step[0], 0.0]), self.robot_xy + np.array([0.0, step[1]])):
                if self._free(alt):
                    new = alt
                    break
            else:
                new = self.robot_xy
            # the measured body velocity is what the move achieved
            world_v = (new - self.robot_xy) / dt
            cb, sb = np.cos(yaw_mid), np.sin(yaw_mid)
            vel[0], vel[1] = cb * world_v[0] + sb * world_v[1], -sb * world_v[0] + cb * world_v[1]
        self.robot_xy = new
        self.robot_yaw = float(wrap_angle(self.robot_yaw + vel[2] * dt))
        self.robot_vel = vel

    def _move_humans(self) -> None:
        """EVT-Bench's walkers: the target walks on whatever the robot does, at a speed redrawn every step; a
        distractor walks only while it is within ``distractor_active_m`` of the robot or the target."""
        hc = self.cfg.humans
        blocked = [h.blocked_ahead(self.humans) for h in self.humans]  # decided on one snapshot for everyone
        tgt_xy = self.humans[0].position
        for h, b in zip(self.humans, blocked):
            lo, hi = hc.target_speed_factor if h.is_target else hc.distractor_speed_factor
            speed = h.speed * float(self._motion_rng.uniform(lo, hi))
            active = True
            if not h.is_target and hc.distractor_active_m > 0:
                here = h.position
                near = min(np.hypot(*(here - self.robot_xy)), np.hypot(*(here - tgt_xy)))
                active = bool(near <= hc.distractor_active_m)
            h.step(self.cfg.dt, speed, active=active, blocked=b)

    def _free(self, xy: np.ndarray) -> bool:
        """Whether the robot may move to ``xy``: no wall or furniture, and (with ``robot_blocked_by_people``) no
        distractor overlapped more than now. People never avoid the robot, so one that walks into it does not pin it:
        moves that leave it are free."""
        r = self.cfg.episode.robot_radius_m
        if not self.episode.scene.grid.is_free(xy, r):
            return False
        if not self.cfg.robot_blocked_by_people:
            return True
        for h in self.humans[1:]:  # the target is not an obstacle: coming within 0.5 m of it is the collision
            d_new = np.hypot(*(h.position - xy))
            if d_new < r + h.cfg.radius_m and d_new < np.hypot(*(h.position - self.robot_xy)):
                return False
        return True

    def _observe(self) -> dict:
        w = self.world
        w.set_robot_pose(self.robot_xy, self.robot_yaw)
        for slot, h in enumerate(self.humans):
            w.set_person_pose(slot, h.position, h.yaw, h.joint_angles())
        rgb, det = w.render(target_id=self.humans[0].id, min_visible_px=self.min_gt_px)
        self.detections: Detections = det
        self.target_px = w.visible_px_of(self.humans[0].id)
        boxes, ids = self.detector(det.boxes_px, det.ids, det.visible_px, self._det_rng)
        boxes, ids, wh = np.asarray(boxes), np.asarray(ids), (self.image_size, self.image_size)
        extra = {}
        if self.expose_target_box:  # the same catalog (unshuffled), plus the target's row in it
            sources = ids if self.detector is gt_detector else np.asarray(self.detector.last_sources)
            cat, slot = labeled_catalog(boxes, ids, sources, self.humans[0].id, wh, self.num_slots)
            found = slot < self.num_slots
            extra["target.box"] = cat.boxes[slot].copy() if found else np.zeros(4, dtype=np.float32)  # (4,)
        else:
            cat = build_catalog(boxes, wh, self.num_slots, ids)
        if self.expose_free_space:
            extra["free_space"] = free_space(self.sim_state(), self.free_space_config)  # (F,) metres
        return {
            "pixels": {"front": rgb.copy()},
            "agent_pos": self.robot_vel.astype(np.float32),
            "catalog.boxes": cat.boxes,
            "catalog.valid": cat.valid,
            "catalog.track_id": cat.track_id,
            **extra,
        }

    def _info(self, final: dict | None) -> dict:
        si = getattr(self, "_step_info", None) if self.t > 0 else None
        info = {
            "following": bool(si["following"]) if si else False,
            "collision": bool(si["collision"]) if si else False,
            "distance": float(np.hypot(*(self.humans[0].position - self.robot_xy))),
            "target_visible_px": int(self.target_px),
            "lost_counter": int(self.lost_counter),
            "blocked": bool(self.blocked),
            "action_clipped": int(self.clipped),
            "is_success": bool(final is not None and final["sr"] > 0),
        }
        if final is not None:
            info.update(final)
        return info
