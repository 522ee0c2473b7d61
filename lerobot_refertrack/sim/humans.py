"""Simulated people: appearance attributes, body geometry, routes and the walking motion. Numpy only.

A person is kinematic: a root pose on the floor plus four hinge angles (hips and shoulders) that swing with the distance
walked. ``body_geometry`` turns the attributes (``schema.ATTRIBUTES``) into the size, position and colour of every
body part, so that the MuJoCo model (``sim/world.py``) can be built once and re-dressed each episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_refertrack.schema import ATTRIBUTES
from lerobot_refertrack.sim.scene import wrap_angle

COLORS_RGB: dict[str, tuple[float, float, float]] = {
    "black": (0.08, 0.08, 0.08),
    "white": (0.93, 0.93, 0.93),
    "gray": (0.5, 0.5, 0.52),
    "red": (0.82, 0.1, 0.1),
    "blue": (0.12, 0.26, 0.82),
    "green": (0.1, 0.6, 0.2),
    "yellow": (0.95, 0.85, 0.12),
    "orange": (0.96, 0.5, 0.08),
    "purple": (0.5, 0.18, 0.66),
    "brown": (0.45, 0.27, 0.11),
}
SKIN_TONES: tuple[tuple[float, float, float], ...] = (
    (0.96, 0.8, 0.69),
    (0.87, 0.67, 0.5),
    (0.68, 0.48, 0.33),
    (0.45, 0.3, 0.2),
)
HAIR_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.1, 0.07, 0.05),
    (0.3, 0.18, 0.08),
    (0.6, 0.45, 0.2),
    (0.2, 0.2, 0.2),
)
HEIGHT_M: dict[str, float] = {"short": 1.58, "average": 1.72, "tall": 1.88}  # standing height per height class
BUILD_WIDTH: dict[str, float] = {"slim": 0.82, "average": 1.0, "broad": 1.25}  # lateral scale per build class

# The body parts of one person, in model order. Limb parts hang from a hip or shoulder hinge.
ROOT_PARTS: tuple[str, ...] = (
    "torso", "pelvis", "hem", "hood", "zip", "skirt", "neck", "head", "hair",
    "cap_crown", "cap_brim", "hat_brim", "hat_crown", "backpack", "shoulder_bag", "strap",
)  # fmt: skip
LIMBS: tuple[str, ...] = ("hip_l", "hip_r", "shoulder_l", "shoulder_r")
LIMB_PARTS: dict[str, tuple[str, ...]] = {
    "hip_l": ("thigh_l", "shin_l", "foot_l"),
    "hip_r": ("thigh_r", "shin_r", "foot_r"),
    "shoulder_l": ("upper_arm_l", "forearm_l", "hand_l"),
    "shoulder_r": ("upper_arm_r", "forearm_r", "hand_r"),
}
PART_TYPES: dict[str, str] = {
    "torso": "ellipsoid", "pelvis": "ellipsoid", "hem": "ellipsoid", "hood": "ellipsoid", "zip": "box",
    "skirt": "cylinder",
    "neck": "capsule", "head": "sphere", "hair": "sphere", "cap_crown": "ellipsoid", "cap_brim": "box",
    "hat_brim": "cylinder", "hat_crown": "cylinder", "backpack": "box", "shoulder_bag": "box", "strap": "box",
    "thigh_l": "capsule", "shin_l": "capsule", "foot_l": "box", "thigh_r": "capsule", "shin_r": "capsule",
    "foot_r": "box", "upper_arm_l": "capsule", "forearm_l": "capsule", "hand_l": "sphere",
    "upper_arm_r": "capsule", "forearm_r": "capsule", "hand_r": "sphere",
}  # fmt: skip


@dataclass(frozen=True)
class HumanConfig:
    """How people look and walk. EVT-Bench's motion (``../shared/docs/REFERTRACK.md``, "How people move"): the
    target walks its route whatever the robot does, its speed redrawn every step; distractors walk only near the
    action; nobody avoids the robot. The differences we keep on purpose are fields named below."""

    radius_m: float = 0.25  # collision disc of a person
    speed_mps: tuple[float, float] = (0.7, 1.1)  # nominal walking speed range
    target_speed_factor: tuple[float, float] = (1 / 3, 1.2)  # the target's speed, redrawn every step, x nominal
    distractor_speed_factor: tuple[float, float] = (0.5, 1.0)  # a distractor's speed, redrawn every step, x nominal
    distractor_active_m: float = 5.0  # distractors walk only within this of the robot or the target (0: always)
    instant_turn_deg: float = 30.0  # a heading change up to this happens at once; larger ones turn in place ...
    turn_in_place_dps: float = 140.0  # ... at this rate (deg/s; EVT-Bench: about 14 deg per 10 Hz step)
    stride_m: float = 1.3  # one full gait cycle per this distance (scaled by height)
    leg_swing_rad: float = 0.45  # hip swing amplitude
    arm_swing_rad: float = 0.35  # shoulder swing amplitude
    # Ours, on purpose: route pauses (EVT-Bench's target walks without pausing). A follower must also stop when the
    # target stops; 0 pauses everywhere gives EVT-Bench's motion.
    pause_count: tuple[int, int] = (0, 2)  # pauses per route, inclusive range
    pause_steps: tuple[int, int] = (10, 30)  # steps per pause, inclusive range
    # People steer clear of other people (never of the robot): here they wait instead of steering.
    yield_distance_m: float = 0.8  # a person waits for someone closer than this ahead of it ...
    yield_half_angle_deg: float = 60.0  # ... within this half-angle of its heading
    max_yield_steps: int = 20  # ... but walks on (through) after waiting this long, so nobody is stuck

    def __post_init__(self) -> None:
        for name in ("target_speed_factor", "distractor_speed_factor", "speed_mps"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"HumanConfig.{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")
        if self.distractor_active_m < 0 or self.instant_turn_deg < 0 or self.turn_in_place_dps <= 0:
            raise ValueError(
                "HumanConfig: distractor_active_m and instant_turn_deg must be >= 0 and turn_in_place_dps > 0, got "
                f"{self.distractor_active_m}, {self.instant_turn_deg}, {self.turn_in_place_dps}"
            )


@dataclass(frozen=True)
class Part:
    pos: tuple[float, float, float]  # in the parent body frame (root or limb)
    size: tuple[float, float, float]  # MuJoCo geom size for its type
    rgba: tuple[float, float, float, float]  # alpha 0 hides the part (not rendered, not in segmentation)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BodyGeometry:
    parts: dict[str, Part]  # every name of ROOT_PARTS and LIMB_PARTS
    limb_pos: dict[str, tuple[float, float, float]]  # hinge positions in the root frame
    height: float  # metres


def sample_attributes(rng: np.random.Generator) -> dict[str, str]:
    """Uniformly random attribute values, one per ``schema.ATTRIBUTES`` name."""
    return {name: values[int(rng.integers(len(values)))] for name, values in ATTRIBUTES.items()}


def validate_attributes(attrs: dict[str, str]) -> None:
    for name, values in ATTRIBUTES.items():
        if attrs.get(name) not in values:
            raise ValueError(f"attribute {name}={attrs.get(name)!r} is not one of {values}")


def body_geometry(attrs: dict[str, str], skin: tuple, hair: tuple, accessory: tuple) -> BodyGeometry:
    """Sizes, positions and colours of every part for these attributes (root frame: x forward, z up, floor z=0)."""
    validate_attributes(attrs)
    H = HEIGHT_M[attrs["height"]]
    s = H / 1.72
    w = BUILD_WIDTH[attrs["build"]]
    top, bottom = COLORS_RGB[attrs["top_color"]] + (1.0,), COLORS_RGB[attrs["bottom_color"]] + (1.0,)
    sk, hr, acc = tuple(skin) + (1.0,), tuple(hair) + (1.0,), tuple(accessory) + (1.0,)
    hide = (0.0, 0.0, 0.0, 0.0)
    hip_z, sh_z = 0.53 * H, 0.815 * H
    head_r = 0.105 * s
    head_z = H - head_r - 0.01 * s
    jacket = attrs["top_kind"] == "jacket"
    tw = 1.07 if jacket else 1.0
    torso_hh = (sh_z - hip_z) / 2 + 0.03 * s
    torso_z = (sh_z + hip_z) / 2 + 0.02 * s
    depth = 0.11 * s * tw
    p: dict[str, Part] = {}
    p["torso"] = Part((0, 0, torso_z), (depth, 0.19 * w * s * tw, torso_hh), top)
    p["pelvis"] = Part((0, 0, hip_z + 0.02 * s), (0.1 * s, 0.16 * w * s, 0.09 * s), bottom)
    p["hem"] = Part((0, 0, hip_z + 0.03 * s), (0.12 * s, 0.185 * w * s, 0.085 * s), top if jacket else hide)
    p["hood"] = Part((-0.08 * s, 0, sh_z + 0.02 * s), (0.07 * s, 0.12 * s, 0.06 * s), top if jacket else hide)
    zip_rgba = (
        (0.15, 0.15, 0.17, 1.0) if attrs["top_color"] in ("white", "yellow", "orange") else (0.85, 0.85, 0.85, 1.0)
    )
    p["zip"] = Part((depth * 0.97, 0, torso_z), (0.012 * s, 0.014 * s, torso_hh * 0.85), zip_rgba if jacket else hide)
    skirt = attrs["bottom_kind"] == "skirt"
    p["skirt"] = Part((0, 0, hip_z - 0.1 * s), (0.2 * w * s, 0.14 * s, 0.0), bottom if skirt else hide)
    p["neck"] = Part((0, 0, sh_z + 0.05 * s), (0.045 * s, 0.035 * s, 0.0), sk)
    p["head"] = Part((0, 0, head_z), (head_r, 0.0, 0.0), sk)
    p["hair"] = Part((-0.015 * s, 0, head_z + 0.018 * s), (head_r * 1.02, 0.0, 0.0), hr)
    cap, hat = attrs["headwear"] == "cap", attrs["headwear"] == "hat"
    p["cap_crown"] = Part((0, 0, head_z + 0.05 * s), (0.112 * s, 0.112 * s, 0.07 * s), acc if cap else hide)
    p["cap_brim"] = Part((0.11 * s, 0, head_z + 0.045 * s), (0.07 * s, 0.08 * s, 0.008 * s), acc if cap else hide)
    p["hat_brim"] = Part((0, 0, head_z + 0.06 * s), (0.2 * s, 0.008 * s, 0.0), acc if hat else hide)
    p["hat_crown"] = Part((0, 0, head_z + 0.11 * s), (0.105 * s, 0.06 * s, 0.0), acc if hat else hide)
    backpack, sbag = attrs["bag"] == "backpack", attrs["bag"] == "shoulder bag"
    p["backpack"] = Part(
        (-(depth + 0.065 * s), 0, torso_z + 0.03 * s), (0.07 * s, 0.15 * w * s, 0.2 * s), acc if backpack else hide
    )
    p["shoulder_bag"] = Part(
        (0.0, -(0.19 * w * s * tw + 0.05 * s), hip_z + 0.02 * s), (0.1 * s, 0.04 * s, 0.1 * s), acc if sbag else hide
    )
    ang = np.deg2rad(35.0)
    strap_q = (float(np.cos(ang / 2)), float(np.sin(ang / 2)), 0.0, 0.0)  # about the body x axis
    p["strap"] = Part((0, 0, torso_z), (depth * 1.08, 0.02 * s, torso_hh * 1.1), acc if sbag else hide, strap_q)
    # legs: the hinge at the hip; the thigh and shin hang along -z
    leg = hip_z - 0.07 * s
    long_legs = attrs["bottom_kind"] == "pants"
    thigh_rgba = sk if skirt else bottom
    shin_rgba = bottom if long_legs else sk
    for side, sign in (("l", 1.0), ("r", -1.0)):
        r_t, r_s = 0.068 * w * s, 0.05 * w * s
        p[f"thigh_{side}"] = Part((0, 0, -0.25 * leg), (r_t, max(0.25 * leg - r_t, 0.01), 0.0), thigh_rgba)
        p[f"shin_{side}"] = Part((0, 0, -0.75 * leg), (r_s, max(0.25 * leg - r_s, 0.01), 0.0), shin_rgba)
        p[f"foot_{side}"] = Part((0.04 * s, 0, -leg - 0.035 * s), (0.12 * s, 0.05 * s, 0.035 * s), (0.12, 0.1, 0.1, 1))
        sleeves = attrs["top_kind"] != "t-shirt"
        r_u, r_f = 0.046 * w * s * tw, 0.04 * w * s
        p[f"upper_arm_{side}"] = Part((0, 0, -0.14 * s), (r_u, 0.14 * s - r_u, 0.0), top)
        p[f"forearm_{side}"] = Part((0, 0, -0.41 * s), (r_f, 0.13 * s - r_f, 0.0), top if sleeves else sk)
        p[f"hand_{side}"] = Part((0, 0, -0.58 * s), (0.045 * s, 0.0, 0.0), sk)
        del sign
    limb_pos = {
        "hip_l": (0.0, 0.085 * w * s, hip_z),
        "hip_r": (0.0, -0.085 * w * s, hip_z),
        "shoulder_l": (0.0, 0.19 * w * s * tw + 0.045 * s, sh_z - 0.03 * s),
        "shoulder_r": (0.0, -(0.19 * w * s * tw + 0.045 * s), sh_z - 0.03 * s),
    }
    return BodyGeometry(parts=p, limb_pos=limb_pos, height=H)


def point_at(route: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` on the polyline ``route`` (N, 2) with cumulative lengths ``cum`` (N,)."""
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(route) - 2))
    seg = cum[i + 1] - cum[i]
    t = 0.0 if seg <= 0 else (s - cum[i]) / seg
    return route[i] + t * (route[i + 1] - route[i])


@dataclass
class Human:
    """One walking person: its route walked segment by segment (sharp corners turned in place), pauses, yielding to
    other people, and the gait phase. It never waits for, nor steers around, the robot."""

    id: int
    attributes: dict[str, str]
    route: np.ndarray  # (N, 2) world waypoints
    speed: float  # nominal speed, m/s
    pauses: list[tuple[float, int]]  # (arc length, steps) pauses along the route
    is_target: bool
    geometry: BodyGeometry
    cfg: HumanConfig = field(default_factory=HumanConfig)
    s: float = 0.0  # arc length walked
    phase: float = 0.0  # gait phase, radians
    pause_left: int = 0  # steps left in the current pause
    next_pause: int = 0  # index into pauses
    status: str = "walking"  # walking, turning (in place), paused (route pause or yielding), waiting, finished
    finished_steps: int | None = None  # steps since the route end, None before
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    yaw: float = 0.0
    yield_steps: int = 0  # consecutive steps spent waiting for another person

    def __post_init__(self) -> None:
        route = np.asarray(self.route, dtype=np.float64)
        if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2:
            raise ValueError(f"route must be (N>=2, 2) world points, got shape {route.shape}")
        keep = np.concatenate([[True], np.hypot(*np.diff(route, axis=0).T) > 1e-6])  # no zero-length segments
        self.route = route[keep]
        if len(self.route) < 2:
            raise ValueError("route must span a positive length, got all points equal")
        seg = np.diff(self.route, axis=0)  # (N-1, 2)
        self.cum = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])  # (N,)
        self.seg_yaw = np.arctan2(seg[:, 1], seg[:, 0])  # (N-1,) heading of each segment
        turn = np.abs(wrap_angle(np.diff(self.seg_yaw)))  # (N-2,) heading change at inner vertices 1..N-2
        self.sharp = np.concatenate([[False], turn > np.deg2rad(self.cfg.instant_turn_deg), [False]])  # (N,)
        self.yaw = float(self.seg_yaw[0])

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    @property
    def position(self) -> np.ndarray:
        return point_at(self.route, self.cum, self.s)

    def _segment(self) -> int:
        """The index of the segment being walked (at a vertex: the one that starts there)."""
        return int(np.clip(np.searchsorted(self.cum, self.s, side="right") - 1, 0, len(self.route) - 2))

    def remaining_route(self) -> np.ndarray:
        i = int(np.searchsorted(self.cum, self.s, side="right"))
        return np.vstack([self.position[None], self.route[i:]])

    def blocked_ahead(self, others: list[Human]) -> bool:
        """Someone stands close ahead, or walks there and has a lower id (so two walkers never wait for each other)."""
        here = self.position
        heading = np.array([np.cos(self.yaw), np.sin(self.yaw)])
        cos_lim = np.cos(np.deg2rad(self.cfg.yield_half_angle_deg))
        for o in others:
            if o is self:
                continue
            v = o.position - here
            d = float(np.hypot(*v))
            if 1e-6 < d < self.cfg.yield_distance_m and float(v @ heading) / d > cos_lim:
                if o.status != "walking" or o.id < self.id:
                    return True
        return False

    def step(self, dt: float, speed: float, active: bool = True, blocked: bool = False) -> None:
        """Advances one step at ``speed`` m/s: finished > route pause > waiting (``active`` False) > yielding >
        turning in place > walking.

        ``blocked`` (from ``blocked_ahead``) makes the person wait, for at most ``max_yield_steps`` in a row. A walk
        stops at a sharp corner (a heading change above ``instant_turn_deg``), where the next steps turn in place.
        """
        j = int(np.argmin(np.abs(self.cum - self.s)))
        if abs(self.cum[j] - self.s) < 1e-6:  # on a vertex up to rounding: exactly on it (a sharp corner is turned)
            self.s = float(self.cum[j])
        before = self.position
        self.yield_steps = self.yield_steps + 1 if blocked else 0
        yield_now = blocked and self.yield_steps <= self.cfg.max_yield_steps
        moved = 0.0
        if self.s >= self.length - 1e-9:
            self.status = "finished"
            self.finished_steps = 0 if self.finished_steps is None else self.finished_steps + 1
        elif self.pause_left > 0:
            self.pause_left -= 1
            self.status = "paused"
        elif not active:
            self.status = "waiting"
        elif yield_now:
            self.status = "paused"
        else:
            i = self._segment()
            err = float(wrap_angle(self.seg_yaw[i] - self.yaw))
            if abs(err) > np.deg2rad(self.cfg.instant_turn_deg) + 1e-9:
                self.status = "turning"
                turn = np.deg2rad(self.cfg.turn_in_place_dps) * dt
                self.yaw = float(wrap_angle(self.yaw + np.clip(err, -turn, turn)))
            else:
                self.status = "walking"
                self.yaw = float(self.seg_yaw[i])
                ds = max(float(speed), 0.0) * dt
                j = i + 1  # the first sharp vertex within reach ends this step's walk there
                while j < len(self.route) - 1 and self.cum[j] < self.s + ds:
                    if self.sharp[j] and self.cum[j] > self.s + 1e-9:
                        ds = self.cum[j] - self.s
                        break
                    j += 1
                if self.next_pause < len(self.pauses) and self.s + ds >= self.pauses[self.next_pause][0]:
                    ds = max(0.0, self.pauses[self.next_pause][0] - self.s)
                    self.pause_left = self.pauses[self.next_pause][1]
                    self.next_pause += 1
                self.s = min(self.s + ds, self.length)
                moved = ds
                self.yaw = float(self.seg_yaw[self._segment()]) if not self.sharp[self._vertex_at_s()] else self.yaw
                self.phase += 2 * np.pi * ds / (self.cfg.stride_m * self.geometry.height / 1.72)
                if self.s >= self.length - 1e-9:
                    self.finished_steps = 0
                    self.status = "finished"
        after = self.position
        self.velocity = (after - before) / dt
        if moved <= 0.0:  # the limbs settle back to standing
            rest = np.round(self.phase / np.pi) * np.pi
            gap = rest - self.phase
            self.phase = float(rest if abs(gap) < 0.3 else self.phase + 0.3 * np.sign(gap))

    def _vertex_at_s(self) -> int:
        """The route vertex the person stands on, or 0 (never sharp) when between vertices."""
        j = int(np.searchsorted(self.cum, self.s - 1e-9))
        return j if j < len(self.cum) and abs(self.cum[j] - self.s) < 1e-9 else 0

    def joint_angles(self) -> np.ndarray:
        """(4,) hinge angles for LIMBS: the legs and arms swing in opposition."""
        legs = self.cfg.leg_swing_rad * np.sin(self.phase)
        arms = self.cfg.arm_swing_rad * np.sin(self.phase)
        return np.array([legs, -legs, -arms, arms])
