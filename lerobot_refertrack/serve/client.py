"""The robot side of ``refertrack-serve``: a small synchronous client (``websockets.sync``).

    with RefertrackClient("ws://127.0.0.1:8765", token="...") as cli:
        cli.reset("Follow the man in the red shirt.")
        reply = cli.step(frame_rgb)                   # JPEG by default; waits for this frame's result
        vx, vy, wz = pure_pursuit(np.array(reply["waypoints"]), PursuitConfig(holonomic=True))

``send_frame`` / ``receive`` stream without waiting (the server keeps only the newest pending frame).
"""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from lerobot_refertrack.serve.server import TOKEN_HEADER


class ServerError(RuntimeError):
    """An error reply of the server: ``code`` and message."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code


def encode_frame(rgb: np.ndarray, encoding: str = "jpeg", quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG (lossy, what a robot streams) or PNG (lossless, for exact comparisons) bytes."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"frame must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        raise ValueError(f"encoding must be 'jpeg' or 'png', got {encoding!r}")
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {rgb.shape} frame as {encoding}")
    return buf.tobytes()


class RefertrackClient:
    def __init__(self, url: str, token: str = "", timeout_s: float = 30.0, max_size: int = 16 * 1024 * 1024) -> None:
        headers = {TOKEN_HEADER: token} if token else None
        try:
            # entered as a context manager (closed in close()), as websockets >= 17.1 asks
            self.ws = connect(url, additional_headers=headers, open_timeout=timeout_s, max_size=max_size).__enter__()
        except InvalidStatus as e:  # the server refused the handshake (wrong token): its body says why
            body = e.response.body.decode(errors="replace").strip()
            raise ServerError(f"http_{e.response.status_code}", body or str(e)) from None
        self.timeout_s = timeout_s
        self._next_id = 0

    def __enter__(self) -> RefertrackClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ws.close()

    def send(self, payload: dict) -> None:
        self.ws.send(json.dumps(payload))

    def receive(self, timeout_s: float | None = None) -> dict:
        return json.loads(self.ws.recv(timeout=self.timeout_s if timeout_s is None else timeout_s))

    def reset(self, instruction: str) -> dict:
        """Starts an episode (the first call also opens the session). Returns the ``ready`` reply."""
        self.send({"type": "reset", "instruction": instruction})
        while True:
            reply = self.receive()
            if reply["type"] == "ready":
                return reply
            if reply["type"] == "error":
                raise ServerError(reply["code"], reply["message"])

    def send_frame(
        self, rgb: np.ndarray, encoding: str = "jpeg", quality: int = 90, velocity: np.ndarray | None = None
    ) -> int:
        """Sends one frame without waiting; returns its id. ``velocity``: the measured (3,) [vx, vy, wz], for a
        checkpoint that reads it (``state_input``)."""
        self._next_id += 1
        data = base64.b64encode(encode_frame(rgb, encoding, quality)).decode("ascii")
        msg = {"type": "frame", "id": self._next_id, "image": data}
        if velocity is not None:
            msg["velocity"] = [float(v) for v in np.asarray(velocity).reshape(3)]
        self.send(msg)
        return self._next_id

    def step(
        self, rgb: np.ndarray, encoding: str = "jpeg", quality: int = 90, velocity: np.ndarray | None = None
    ) -> dict:
        """Sends one frame and waits for its result (earlier results still in flight are skipped)."""
        fid = self.send_frame(rgb, encoding, quality, velocity)
        while True:
            reply = self.receive()
            if reply.get("id") != fid:
                continue
            if reply["type"] == "error":
                raise ServerError(reply["code"], reply["message"])
            return reply
