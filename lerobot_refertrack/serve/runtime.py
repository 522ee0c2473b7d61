"""One policy, one detector, many sessions: the inference core that ``refertrack-serve`` runs off the event loop.

A ``Session`` owns everything that belongs to one robot: its instruction, the policy's streaming memory (history
tokens and referred-box FIFO), and its ByteTrack. ``Runtime.step`` swaps the session's memory into the shared policy,
runs detector -> catalog -> the checkpoint's preprocessor -> ``select_action`` -> postprocessor, and reads the
referred slot, box, track id and waypoints back. Steps are serialized (one inference thread), so no session ever
sees another's state.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from lerobot_refertrack import schema
from lerobot_refertrack.perception.detector import PIXEL_DETECTORS, PixelPersonDetector, make_detector
from lerobot_refertrack.perception.tracking import PersonTracker
from lerobot_refertrack.policy.memory import StreamMemory
from lerobot_refertrack.policy.processor_detector import RefertrackDetectorProcessorStep, detect_catalog


class FrameError(ValueError):
    """A frame the server refuses, with a machine-readable ``code`` for the reply."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class ImageLimits:
    max_pixels: int = 1920 * 1080  # decoded width * height accepted
    max_side: int = 4096  # longest side accepted (px)


def check_image_header(data: bytes, limits: ImageLimits) -> tuple[int, int, str]:
    """(width, height, format) from the header alone (nothing decoded), or FrameError: not an image, too large."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            w, h = im.size
            fmt = im.format
    except Exception as e:  # PIL raises several types on garbage
        raise FrameError("bad_image", f"the image bytes are not a JPEG or PNG ({len(data)} bytes): {e}") from None
    if fmt not in ("JPEG", "PNG"):
        raise FrameError("bad_image", f"the image must be JPEG or PNG, got {fmt}")
    if w * h > limits.max_pixels or max(w, h) > limits.max_side:
        raise FrameError(
            "image_too_large",
            f"image is {w}x{h}; the server accepts at most {limits.max_pixels} pixels and {limits.max_side} px a side",
        )
    return w, h, fmt


def parse_velocity(value, required: bool) -> np.ndarray | None:
    """A frame's ``"velocity"`` (the robot's measured [vx, vy, wz], SI units) -> (3,) float32, or None when absent
    and not ``required`` (a checkpoint with ``state_input`` needs it)."""
    if value is None:
        if required:
            raise FrameError(
                "missing_velocity",
                'this checkpoint reads the measured velocity (state_input): send "velocity": [vx, vy, wz] with every '
                "frame",
            )
        return None
    ok = isinstance(value, list) and len(value) == 3
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    if not ok:
        raise FrameError("bad_velocity", f'"velocity" must be three finite numbers [vx, vy, wz], got {value!r}')
    return np.asarray(value, dtype=np.float32)


def decode_image(data: bytes, limits: ImageLimits) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W, 3) uint8 RGB. The size is checked from the header before anything is decoded."""
    w, h, fmt = check_image_header(data, limits)
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FrameError("bad_image", f"the {fmt} image ({w}x{h}) could not be decoded (truncated?)")
    return np.ascontiguousarray(bgr[..., ::-1])


@dataclass
class Session:
    id: int
    instruction: str
    memory: StreamMemory
    tracker: PersonTracker
    handled: int = 0  # frames run through the policy since the last reset
    dropped: int = 0  # frames superseded by a newer one while inference ran (whole connection)
    errors: int = 0  # frames refused (whole connection)
    last: dict = field(default_factory=dict)


class Runtime:
    """Loads a checkpoint and a detector once; runs one session's frame at a time."""

    def __init__(self, policy_path: str, detector: str = "auto", device: str = "cpu") -> None:
        from lerobot.policies.factory import make_pre_post_processors

        from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy

        self.policy_path, self.device = policy_path, device
        local = Path(policy_path)
        if (local.is_absolute() or policy_path.startswith(".") or local.exists()) and not (
            local / "config.json"
        ).is_file():
            raise FileNotFoundError(
                f"--policy.path {policy_path}: no config.json there; expected a checkpoint's pretrained_model directory"
            )
        named = detector not in ("auto", "checkpoint")
        if named and (detector == "none" or detector.partition(":")[0] not in PIXEL_DETECTORS):
            raise ValueError(
                f"--detector must be 'auto', 'checkpoint' or a pixel detector {PIXEL_DETECTORS}, got {detector!r}"
            )
        cfg = RefertrackConfig.from_pretrained(policy_path)
        cfg.device = device
        self.policy = RefertrackPolicy.from_pretrained(policy_path, config=cfg).to(device).eval()
        self.config = self.policy.config
        self.pre, self.post = make_pre_post_processors(
            policy_cfg=cfg,
            pretrained_path=policy_path,
            preprocessor_overrides={"device_processor": {"device": device}},
        )
        step = next((s for s in self.pre.steps if isinstance(s, RefertrackDetectorProcessorStep)), None)
        if detector == "auto":  # the checkpoint's own, else the paper's YOLO11x
            detector = "checkpoint" if step is not None else "yolo"
        if detector == "checkpoint":
            if step is None:
                raise ValueError(
                    f"the checkpoint {policy_path} has no detector step (its config says detector='none'): "
                    "pass --detector hog|yolo|yolo:<weights>"
                )
            self.detector_spec, self.detector = step.detector, step._detector  # the checkpoint's, loaded once
        else:
            self.detector_spec = detector
            self.detector: PixelPersonDetector = make_detector(detector)
        self.num_slots = self.config.num_slots
        self._next_id = 0

    def new_session(self, instruction: str) -> Session:
        self._next_id += 1
        mem = StreamMemory(self.config.history_len - 1, keep_frames=self.config.recompute_history)
        return Session(self._next_id, instruction, mem, PersonTracker(self.detector.tracker.config))

    def reset_session(self, session: Session, instruction: str) -> None:
        """New episode on the same connection: fresh history, fresh tracker, new instruction."""
        session.instruction = instruction
        session.memory.reset()
        session.tracker.reset()
        session.handled = 0

    @torch.no_grad()
    def step(self, session: Session, rgb: np.ndarray, velocity: np.ndarray | None = None) -> dict:
        """One frame of one session -> the reply's payload (waypoints, command, slot, box, track id, timings).
        ``velocity``: the robot's measured (3,) [vx, vy, wz], for a checkpoint with ``state_input``."""
        t0 = time.perf_counter()
        cat = detect_catalog(self.detector, session.tracker, rgb, self.num_slots)
        t1 = time.perf_counter()
        obs = {schema.IMAGE_KEY: torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0}  # (3, H, W) in [0, 1]
        obs |= {k: torch.from_numpy(v) for k, v in cat.items()}
        obs[schema.TASK_KEY] = session.instruction
        if velocity is not None:
            obs[schema.STATE_KEY] = torch.from_numpy(velocity)
        self.policy.memory = session.memory  # this session's history, never another's
        batch = self.pre(obs)
        action = self.post(self.policy.select_action(batch))  # (1, 3)
        out = self.policy.last_output
        t2 = time.perf_counter()
        session.handled += 1
        slot = int(out["slot"][0])
        k = self.num_slots
        reply = {
            "step": session.handled,
            "instruction": session.instruction,
            "memory_steps": int(session.memory.steps),
            "command": dict(zip(schema.ACTION_NAMES, action[0].tolist(), strict=True)),
            "waypoints": out["waypoints"][0].cpu().tolist(),  # (M, 3) x, y, theta in the body frame
            "slot": slot,
            "no_exist": slot == k,
            "box": None if slot == k else out["box"][0].cpu().tolist(),  # normalized xyxy of the referred person
            "track_id": int(out["track_id"][0]) if "track_id" in out else -1,
            "num_detections": int(cat[schema.CATALOG_VALID_KEY].sum()),
            "timing_ms": {"detect": 1000 * (t1 - t0), "policy": 1000 * (t2 - t1)},
        }
        session.last = reply
        return reply
