"""The dataset feature schema: the one contract between the simulator, the data tools and the policy.

Pure Python (no torch, no numpy), so the simulator can import it. Every key the policy reads, the collector writes
and the env emits is named here, with its shape, dtype and unit.

Conventions
- Boxes are normalized ``xyxy`` in [0, 1] of the image width/height; an all-zero row means "padding" or "not seen".
- Catalog rows are real detections where ``valid == 1``; slot ``K`` (one past the last row) is the virtual
  ``<NO_EXIST>``.
- The action is the body-frame base velocity ``[vx, vy, wz]`` in SI units (m/s, m/s, rad/s), x forward, y left,
  z up (counter-clockwise positive). LeKiwi names its linear velocities ``x.vel``/``y.vel`` in m/s, which we reuse; its
  ``theta.vel`` is in deg/s, so ours is named ``omega.vel`` (rad/s) to make a unit mismatch fail loudly, not silently.
- Labels are named ``observation.*`` because LeRobot drops every other dataset column before the policy sees the batch.
  They exist only in datasets: the policy never needs them at eval or on a robot.
"""

from __future__ import annotations

IMAGE_KEY = "observation.images.front"  # (3, H, W) uint8 video in the dataset; float [0, 1] in the policy
STATE_KEY = "observation.state"  # (3,) float32: the robot's measured base velocity [vx, vy, wz], SI units
CATALOG_BOXES_KEY = "observation.catalog.boxes"  # (K, 4) float32: detections of this frame, normalized xyxy
CATALOG_VALID_KEY = "observation.catalog.valid"  # (K,) float32 0/1: real rows (not bool: LeRobot cannot normalize bool)
CATALOG_TRACK_ID_KEY = "observation.catalog.track_id"  # (K,) int64: tracker ids, -1 for padding
TARGET_SLOT_KEY = "observation.target.slot"  # (1,) int64 label: the target's catalog row, or K for <NO_EXIST>
TARGET_BOX_KEY = "observation.target.box"  # (4,) float32 label: the target's normalized box, zeros when not visible
TARGET_ATTRS_KEY = "observation.target.attributes"  # (A,) int64 label: attribute class ids, -1 unknown
SAMPLE_IS_QA_KEY = "observation.sample.is_qa"  # (1,) float32: 1 for a Refer-QA sample (no action loss), 0 for nav
ACTION_KEY = "action"  # (3,) float32: base velocity command, ACTION_NAMES / ACTION_UNITS
TASK_KEY = "task"  # str: the instruction

ACTION_NAMES: tuple[str, ...] = ("x.vel", "y.vel", "omega.vel")
ACTION_UNITS: tuple[str, ...] = ("m/s", "m/s", "rad/s")
STATE_NAMES: tuple[str, ...] = ("x.vel", "y.vel", "omega.vel")
BOX_NAMES: tuple[str, ...] = ("x1", "y1", "x2", "y2")

# Keys that carry geometry, masks, ids or labels: never mean/std-normalized.
UNNORMALIZED_KEYS: tuple[str, ...] = (
    CATALOG_BOXES_KEY,
    CATALOG_VALID_KEY,
    CATALOG_TRACK_ID_KEY,
    TARGET_SLOT_KEY,
    TARGET_BOX_KEY,
    TARGET_ATTRS_KEY,
    SAMPLE_IS_QA_KEY,
)
# Keys that only exist in datasets (labels). The policy must run without them.
LABEL_KEYS: tuple[str, ...] = (TARGET_SLOT_KEY, TARGET_BOX_KEY, TARGET_ATTRS_KEY, SAMPLE_IS_QA_KEY)

# Appearance attributes of a simulated person. Order is the order of TARGET_ATTRS_KEY; values are class ids.
ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "top_color": ("black", "white", "gray", "red", "blue", "green", "yellow", "orange", "purple", "brown"),
    "top_kind": ("t-shirt", "long-sleeve top", "jacket"),
    "bottom_color": ("black", "white", "gray", "red", "blue", "green", "yellow", "orange", "purple", "brown"),
    "bottom_kind": ("pants", "shorts", "skirt"),
    "headwear": ("none", "cap", "hat"),
    "bag": ("none", "backpack", "shoulder bag"),
    "build": ("slim", "average", "broad"),
    "height": ("short", "average", "tall"),
}
ATTRIBUTE_NAMES: tuple[str, ...] = tuple(ATTRIBUTES)
ATTRIBUTE_CARDINALITY: tuple[int, ...] = tuple(len(v) for v in ATTRIBUTES.values())

NO_EXIST_TOKEN = "<NO_EXIST>"
REFER_QA_PROMPT = "Please find {caption} in the video. Answer with object indexes."


def dataset_features(num_slots: int, image_size: int, use_videos: bool = True) -> dict[str, dict]:
    """The LeRobotDataset ``features`` dict for ``num_slots`` catalog rows and square ``image_size`` frames."""
    if num_slots < 1:
        raise ValueError(f"num_slots must be >= 1, got {num_slots}")
    if image_size < 16:
        raise ValueError(f"image_size must be >= 16 pixels, got {image_size}")
    return {
        IMAGE_KEY: {
            "dtype": "video" if use_videos else "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        STATE_KEY: {"dtype": "float32", "shape": (3,), "names": list(STATE_NAMES)},
        CATALOG_BOXES_KEY: {"dtype": "float32", "shape": (num_slots, 4), "names": None},
        CATALOG_VALID_KEY: {"dtype": "float32", "shape": (num_slots,), "names": None},
        CATALOG_TRACK_ID_KEY: {"dtype": "int64", "shape": (num_slots,), "names": None},
        TARGET_SLOT_KEY: {"dtype": "int64", "shape": (1,), "names": None},
        TARGET_BOX_KEY: {"dtype": "float32", "shape": (4,), "names": list(BOX_NAMES)},
        TARGET_ATTRS_KEY: {"dtype": "int64", "shape": (len(ATTRIBUTES),), "names": list(ATTRIBUTE_NAMES)},
        SAMPLE_IS_QA_KEY: {"dtype": "float32", "shape": (1,), "names": None},
        ACTION_KEY: {"dtype": "float32", "shape": (3,), "names": list(ACTION_NAMES)},
    }
