"""The dataset feature schema: the one contract between the simulator, the data tools and the policy.

Pure Python (no torch, no numpy), so the simulator can import it. Every key the policy reads, the collector writes
and the env emits is named here, with its shape, dtype and unit.

Conventions
- Every dataset feature other than the camera is a 1-D vector with ``names`` (LeRobot's dataset tools,
  ``lerobot-edit-dataset`` and ``aggregate_datasets``, write and reduce non-image features as 1-D vectors). The
  catalog is therefore stored flat, ``4K`` floats named ``slot0.x1 ... slotK-1.y2``; the env and the policy use it as
  ``(K, 4)`` rows. ``catalog_boxes_flat`` / ``catalog_boxes_rows`` below are the one conversion between the two.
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

from typing import Any, Protocol

IMAGE_KEY = "observation.images.front"  # (3, H, W) uint8 video in the dataset; float [0, 1] in the policy
STATE_KEY = "observation.state"  # (3,) float32: the robot's measured base velocity [vx, vy, wz], SI units
CATALOG_BOXES_KEY = "observation.catalog.boxes"  # (4K,) float32 in datasets, (K, 4) rows in the env and the policy:
# the detections of this frame, normalized xyxy; slot k is [4k, 4k + 4) of the flat vector
CATALOG_VALID_KEY = "observation.catalog.valid"  # (K,) float32 0/1: real rows (not bool: LeRobot cannot normalize bool)
CATALOG_TRACK_ID_KEY = "observation.catalog.track_id"  # (K,) int64: tracker ids, -1 for padding
TARGET_SLOT_KEY = "observation.target.slot"  # (1,) int64 label: the target's catalog row, or K for <NO_EXIST>
TARGET_BOX_KEY = "observation.target.box"  # (4,) float32 label: the target's normalized box, zeros when not visible
TARGET_ATTRS_KEY = "observation.target.attributes"  # (A,) int64 label: attribute class ids, -1 unknown
TVBI_BOX_KEY = "observation.tvbi.box"  # (4,) float32 label: the box the driver's TVBI queue received at this frame,
# zeros for none: a DAgger round's referred boxes (its closed-loop history), the target's box when the expert drives
FREE_SPACE_KEY = "observation.free_space"  # (F,) float32 label, metres: free floor along each image column's
# bearing (left to right) before a static obstacle, clipped at FREE_SPACE_RANGE_M; -1 = unknown (Refer-QA rows)
SAMPLE_IS_QA_KEY = "observation.sample.is_qa"  # (1,) float32: 1 for a Refer-QA sample (no action loss), 0 for nav
ACTION_KEY = "action"  # (3,) float32: base velocity command, ACTION_NAMES / ACTION_UNITS
TASK_KEY = "task"  # str: the instruction

FREE_SPACE_COLUMNS = 16  # F: the label's columns (the tiny CNN's 16x16 map has 16)
FREE_SPACE_RANGE_M = 4.0  # its ceiling: farther is "free"

ACTION_NAMES: tuple[str, ...] = ("x.vel", "y.vel", "omega.vel")
ACTION_UNITS: tuple[str, ...] = ("m/s", "m/s", "rad/s")
STATE_NAMES: tuple[str, ...] = ("x.vel", "y.vel", "omega.vel")
BOX_NAMES: tuple[str, ...] = ("x1", "y1", "x2", "y2")

# Keys that only exist in datasets (labels). The policy must run without them.
LABEL_KEYS: tuple[str, ...] = (
    TARGET_SLOT_KEY,
    TARGET_BOX_KEY,
    TARGET_ATTRS_KEY,
    TVBI_BOX_KEY,
    FREE_SPACE_KEY,
    SAMPLE_IS_QA_KEY,
)
# Keys that carry geometry, masks, ids or labels: never mean/std-normalized.
UNNORMALIZED_KEYS: tuple[str, ...] = (CATALOG_BOXES_KEY, CATALOG_VALID_KEY, CATALOG_TRACK_ID_KEY, *LABEL_KEYS)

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


class _Reshapable(Protocol):
    """A numpy array or a torch tensor: what the catalog conversion needs of it."""

    @property
    def shape(self) -> tuple[int, ...]: ...

    def reshape(self, *shape: int) -> Any: ...


def check_state_names(names, field: str) -> tuple[str, ...]:
    """``names`` as a tuple, or a ValueError naming ``field`` unless it is a non-empty subset of ``STATE_NAMES``."""
    names = tuple(names)
    if not names or any(n not in STATE_NAMES for n in names):
        raise ValueError(f"{field} must be a non-empty subset of {list(STATE_NAMES)}, got {list(names)}")
    return names


def catalog_box_names(num_slots: int) -> list[str]:
    """The names of the flat catalog's ``4K`` floats: ``slot0.x1, slot0.y1, ..., slotK-1.y2``."""
    return [f"{name}.{c}" for name in slot_names(num_slots) for c in BOX_NAMES]


def slot_names(num_slots: int) -> list[str]:
    """The names of a per-slot ``(K,)`` feature (the valid mask, the track ids): ``slot0 ... slotK-1``."""
    return [f"slot{k}" for k in range(num_slots)]


def free_space_names() -> list[str]:
    """The names of the free-space label's ``F`` floats, left to right: ``col0 ... colF-1``."""
    return [f"col{c}" for c in range(FREE_SPACE_COLUMNS)]


def catalog_boxes_flat[A: _Reshapable](rows: A) -> A:
    """(..., K, 4) catalog rows -> (..., 4K), the dataset layout (slot k at [4k, 4k + 4)). numpy or torch."""
    shape = tuple(rows.shape)
    if len(shape) < 2 or shape[-1] != 4:
        raise ValueError(f"{CATALOG_BOXES_KEY} rows must have shape (..., K, 4), got {shape}")
    return rows.reshape(*shape[:-2], shape[-2] * 4)


def catalog_boxes_rows[A: _Reshapable](flat: A) -> A:
    """(..., 4K) dataset layout -> (..., K, 4) catalog rows; the inverse of ``catalog_boxes_flat``. numpy or torch."""
    shape = tuple(flat.shape)
    if len(shape) < 1 or shape[-1] % 4:
        raise ValueError(f"a flat {CATALOG_BOXES_KEY} must have shape (..., 4K), got {shape}")
    return flat.reshape(*shape[:-1], shape[-1] // 4, 4)


def as_catalog_rows[A: _Reshapable](boxes: A, num_slots: int) -> A:
    """Either layout -> (..., N, 4) rows, told apart by the last axis.

    A last axis of 4 is rows already: the env's ``(N, 4)`` or ``(B, N, 4)``, any N. A last axis of ``4 * num_slots``
    is the dataset's flat layout: ``(4K,)``, ``(B, 4K)`` or a training window ``(B, T, 4K)``. With ``num_slots == 1``
    both are 4 and cannot be told apart, so it needs ``num_slots >= 2``.
    """
    if num_slots < 2:
        raise ValueError(f"num_slots must be >= 2 to tell the flat catalog (4K,) from rows (K, 4), got {num_slots}")
    shape = tuple(boxes.shape)
    if len(shape) >= 2 and shape[-1] == 4:
        return boxes
    if len(shape) >= 1 and shape[-1] == 4 * num_slots:
        return catalog_boxes_rows(boxes)
    raise ValueError(
        f"{CATALOG_BOXES_KEY} must be rows (..., N, 4) or flat (..., 4K) with K=num_slots={num_slots} "
        f"(last axis {4 * num_slots}), got shape {shape}"
    )


def dataset_features(num_slots: int, image_size: int, use_videos: bool = True) -> dict[str, dict]:
    """The LeRobotDataset ``features`` dict for ``num_slots`` catalog rows and square ``image_size`` frames.

    Every feature but the camera is a named 1-D vector, the catalog flat (``catalog_boxes_flat``).
    """
    if num_slots < 1:
        raise ValueError(f"num_slots must be >= 1, got {num_slots}")
    if image_size < 16:
        raise ValueError(f"image_size must be >= 16 pixels, got {image_size}")
    slots = slot_names(num_slots)
    return {
        IMAGE_KEY: {
            "dtype": "video" if use_videos else "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        STATE_KEY: {"dtype": "float32", "shape": (3,), "names": list(STATE_NAMES)},
        CATALOG_BOXES_KEY: {"dtype": "float32", "shape": (4 * num_slots,), "names": catalog_box_names(num_slots)},
        CATALOG_VALID_KEY: {"dtype": "float32", "shape": (num_slots,), "names": slots},
        CATALOG_TRACK_ID_KEY: {"dtype": "int64", "shape": (num_slots,), "names": list(slots)},
        TARGET_SLOT_KEY: {"dtype": "int64", "shape": (1,), "names": ["slot"]},
        TARGET_BOX_KEY: {"dtype": "float32", "shape": (4,), "names": list(BOX_NAMES)},
        TARGET_ATTRS_KEY: {"dtype": "int64", "shape": (len(ATTRIBUTES),), "names": list(ATTRIBUTE_NAMES)},
        TVBI_BOX_KEY: {"dtype": "float32", "shape": (4,), "names": list(BOX_NAMES)},
        FREE_SPACE_KEY: {"dtype": "float32", "shape": (FREE_SPACE_COLUMNS,), "names": free_space_names()},
        SAMPLE_IS_QA_KEY: {"dtype": "float32", "shape": (1,), "names": ["is_qa"]},
        ACTION_KEY: {"dtype": "float32", "shape": (3,), "names": list(ACTION_NAMES)},
    }
