"""Shared pieces of the real-world-path tests: a tiny checkpoint with a detector step, the bus photograph."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

HAS_ULTRALYTICS = importlib.util.find_spec("ultralytics") is not None
needs_ultralytics = pytest.mark.skipif(not HAS_ULTRALYTICS, reason="ultralytics (the 'yolo' extra) is not installed")

# The four people of ultralytics' assets/bus.jpg (810x1080), pixel xyxy, read off the photograph.
BUS_PEOPLE = np.array([[50, 400, 245, 905], [220, 405, 345, 860], [665, 375, 810, 880], [0, 550, 65, 875]], float)


def bus_photo() -> np.ndarray:
    """ultralytics' bundled photograph of people at a bus, (1080, 810, 3) uint8 RGB."""
    import ultralytics

    path = Path(ultralytics.__file__).parent / "assets" / "bus.jpg"
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def strong_person_yolo(detector) -> None:
    """Makes a random-weight YOLO11 (built from its yaml) report 'person' everywhere with high confidence, so the
    path past NMS carries boxes: the class-0 logit bias of every detection scale is raised to +6."""
    head = detector.model.model.model[-1]
    for branch in head.cv3:
        branch[-1].bias.data[0] = 6.0


# A small tiny-preset model (fast on a CPU); the real-world tests run it from pixels.
SMALL = dict(
    history_len=4,
    max_instruction_tokens=40,
    fine_grid=4,
    tiny_llm_hidden_size=32,
    tiny_llm_layers=2,
    tiny_llm_heads=2,
    tiny_llm_kv_heads=1,
    tiny_llm_intermediate_size=64,
    cnn_channels=(8, 16, 16, 16, 16),
    pointer_dim=16,
)


def small_config(detector: str = "hog", image_size: int = 64, num_slots: int = 4):
    from lerobot_refertrack.serve.checkpoint import tiny_deploy_config

    return tiny_deploy_config(detector, image_size, num_slots, **SMALL)


def small_checkpoint(path, detector: str = "hog", image_size: int = 64, num_slots: int = 4):
    from lerobot_refertrack.serve.checkpoint import write_tiny_checkpoint

    return write_tiny_checkpoint(path, detector, image_size, num_slots, **SMALL)
