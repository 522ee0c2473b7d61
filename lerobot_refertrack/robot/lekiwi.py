"""Our base command -> LeKiwi's nine action keys (pure Python, no LeKiwi import: it runs without the hardware).

LeKiwi (``lerobot.robots.lekiwi``) takes ``arm_<joint>.pos`` for six arm joints and ``x.vel``, ``y.vel`` (m/s, body
frame, x forward, y left, as ours) and ``theta.vel`` in **deg/s** (counter-clockwise positive). Ours is ``omega.vel``
in rad/s, named differently on purpose. The arm is held at its last measured position while the base follows.
Speeds are clipped to the limits in ``LeKiwiMapping`` (LeKiwi's keyboard "fast" setting: 0.3 m/s and 90 deg/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot_refertrack import schema

LEKIWI_ARM_KEYS: tuple[str, ...] = (
    "arm_shoulder_pan.pos",
    "arm_shoulder_lift.pos",
    "arm_elbow_flex.pos",
    "arm_wrist_flex.pos",
    "arm_wrist_roll.pos",
    "arm_gripper.pos",
)
LEKIWI_BASE_KEYS: tuple[str, ...] = ("x.vel", "y.vel", "theta.vel")
LEKIWI_ACTION_KEYS: tuple[str, ...] = LEKIWI_ARM_KEYS + LEKIWI_BASE_KEYS


@dataclass(frozen=True)
class LeKiwiMapping:
    max_xy_mps: float = 0.3  # |x.vel|, |y.vel| limit (LeKiwi's keyboard "fast")
    max_theta_degps: float = 90.0  # |theta.vel| limit (LeKiwi's keyboard "fast")

    def __post_init__(self) -> None:
        if self.max_xy_mps <= 0 or self.max_theta_degps <= 0:
            raise ValueError(f"limits must be > 0, got {self.max_xy_mps} m/s and {self.max_theta_degps} deg/s")


def to_lekiwi_action(action: dict[str, float], arm_hold: dict[str, float], mapping: LeKiwiMapping | None = None):
    """``{x.vel, y.vel, omega.vel}`` (m/s, m/s, rad/s) + the arm's last ``.pos`` -> LeKiwi's 9-key action dict."""
    m = mapping or LeKiwiMapping()
    missing = [k for k in schema.ACTION_NAMES if k not in action]
    if missing:
        raise ValueError(f"action lacks {missing}; expected {list(schema.ACTION_NAMES)} (m/s, m/s, rad/s)")
    if "theta.vel" in action:
        raise ValueError("action has LeKiwi's 'theta.vel' (deg/s); ours is 'omega.vel' in rad/s: pass ours")
    arm_missing = [k for k in LEKIWI_ARM_KEYS if k not in arm_hold]
    if arm_missing:
        raise ValueError(f"arm_hold lacks {arm_missing}: pass the arm's last observed positions (LeKiwi's .pos keys)")
    vals = [float(action[k]) for k in schema.ACTION_NAMES]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"action must be finite, got {dict(zip(schema.ACTION_NAMES, vals))}")
    vx, vy, wz = vals
    clip = lambda v, lim: max(-lim, min(lim, v))  # noqa: E731
    out = {k: float(arm_hold[k]) for k in LEKIWI_ARM_KEYS}
    out["x.vel"] = clip(vx, m.max_xy_mps)
    out["y.vel"] = clip(vy, m.max_xy_mps)
    out["theta.vel"] = clip(math.degrees(wz), m.max_theta_degps)
    return out


def from_lekiwi_state(observation: dict[str, float]) -> dict[str, float]:
    """LeKiwi's measured base velocity -> our state names (``theta.vel`` deg/s -> ``omega.vel`` rad/s)."""
    missing = [k for k in LEKIWI_BASE_KEYS if k not in observation]
    if missing:
        raise ValueError(f"LeKiwi observation lacks {missing}")
    return {
        "x.vel": float(observation["x.vel"]),
        "y.vel": float(observation["y.vel"]),
        "omega.vel": math.radians(float(observation["theta.vel"])),
    }
