"""``refertrack-serve``: the WebSocket inference server (``websockets``, the ``serve`` extra). Protocol: README.

    python -m lerobot_refertrack.serve.server --policy.path outputs/train/.../pretrained_model --detector hog

Loads a checkpoint and a detector once; every connection owns a session (instruction, history, tracker). While a
session's frame is in inference, only its newest pending frame is kept: older ones are dropped and counted. Inference
runs on one worker thread, so the event loop keeps reading every connection. Bad input is answered with an error
message naming the problem and never touches another session; the server binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import binascii
import hmac
import json
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus

import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from lerobot_refertrack.serve.runtime import (
    FrameError,
    ImageLimits,
    Runtime,
    Session,
    check_image_header,
    decode_image,
    parse_velocity,
)

log = logging.getLogger("refertrack.serve")
PROTOCOL_VERSION = 1
TOKEN_HEADER = "X-Refertrack-Token"


@dataclass
class ServeConfig:
    host: str = "127.0.0.1"  # loopback by default: expose on purpose (0.0.0.0) and with a token
    port: int = 8765
    token: str = ""  # shared secret; "" = none. Clients send it in the X-Refertrack-Token header
    max_message_bytes: int = 4 * 1024 * 1024  # a larger message closes the connection (1009 "message too big")
    max_pixels: int = 1920 * 1080  # decoded width * height accepted
    max_side: int = 4096  # longest image side accepted
    max_instruction_chars: int = 1000  # longer instructions are refused


class Server:
    """The sessions' bookkeeping around one ``Runtime``."""

    def __init__(self, runtime: Runtime, config: ServeConfig) -> None:
        self.runtime, self.config = runtime, config
        self.limits = ImageLimits(config.max_pixels, config.max_side)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="refertrack-infer")
        self.sessions: dict[int, Session] = {}
        self.totals = {"connections": 0, "frames": 0, "dropped": 0, "errors": 0}

    # -- HTTP: health and auth, before the WebSocket handshake -------------------------------------------------
    def process_request(self, connection: ServerConnection, request):
        if request.path.split("?")[0] == "/health":
            body = {
                "status": "ok",
                "protocol": PROTOCOL_VERSION,
                "policy": self.runtime.policy_path,
                "detector": self.runtime.detector_spec,
                "num_slots": self.runtime.num_slots,
                "sessions": len(self.sessions),
                **self.totals,
            }
            return connection.respond(HTTPStatus.OK, json.dumps(body) + "\n")
        if self.config.token:
            got = request.headers.get(TOKEN_HEADER, "")
            if not hmac.compare_digest(got.encode(), self.config.token.encode()):
                what = "missing" if not got else "wrong"
                return connection.respond(HTTPStatus.UNAUTHORIZED, f"{what} token: send the {TOKEN_HEADER} header\n")
        return None

    # -- one connection ----------------------------------------------------------------------------------------
    async def handle(self, ws: ServerConnection) -> None:
        self.totals["connections"] += 1
        state = _Conn(ws, self)
        worker = asyncio.create_task(self._worker(state))
        try:
            async for message in ws:
                await self._on_message(state, message)
        except ConnectionClosed:
            pass
        finally:
            state.closed = True
            state.wake.set()
            await worker
            if state.session is not None:
                self.sessions.pop(state.session.id, None)

    async def _on_message(self, state: _Conn, message: str | bytes) -> None:
        if isinstance(message, bytes):
            return await state.error("bad_message", "send JSON text messages (see the protocol); got a binary message")
        try:
            msg = json.loads(message)
        except json.JSONDecodeError as e:
            return await state.error("bad_json", f"message is not valid JSON: {e.msg} at char {e.pos}")
        if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
            return await state.error("bad_message", 'a message must be a JSON object with a "type" string')
        kind = msg["type"]
        if kind == "reset":
            return await self._on_reset(state, msg)
        if kind == "frame":
            return await self._on_frame(state, msg)
        if kind == "stats":
            s = state.session
            return await state.send({"type": "stats", **({} if s is None else _counters(s))})
        return await state.error("bad_message", f"unknown message type {kind!r}; expected 'reset', 'frame' or 'stats'")

    async def _on_reset(self, state: _Conn, msg: dict) -> None:
        instr = msg.get("instruction")
        if not isinstance(instr, str) or not instr.strip():
            return await state.error("missing_instruction", 'a reset needs a non-empty "instruction" string')
        if len(instr) > self.config.max_instruction_chars:
            return await state.error(
                "bad_instruction", f"instruction has {len(instr)} chars; at most {self.config.max_instruction_chars}"
            )
        state.pending = None  # a frame of the previous episode must not run in the new one
        if state.session is None:
            state.session = self.runtime.new_session(instr)
            self.sessions[state.session.id] = state.session
        else:
            await state.idle()  # never reset the memory under a running step
            self.runtime.reset_session(state.session, instr)
        await state.send(
            {
                "type": "ready",
                "session": state.session.id,
                "protocol": PROTOCOL_VERSION,
                "num_slots": self.runtime.num_slots,
            }
        )

    async def _on_frame(self, state: _Conn, msg: dict) -> None:
        fid = msg.get("id")
        if state.session is None:
            return await state.error("no_session", 'send {"type": "reset", "instruction": ...} before frames', fid)
        instr = msg.get("instruction")
        if instr is not None and instr != state.session.instruction:
            return await state.error(
                "instruction_changed", "the frame's instruction differs from the session's: send a reset first", fid
            )
        data = msg.get("image")
        if not isinstance(data, str) or not data:
            return await state.error("missing_image", 'a frame needs "image": base64 JPEG or PNG bytes', fid)
        try:
            raw = base64.b64decode(data, validate=True)
        except (binascii.Error, ValueError):
            return await state.error("bad_image", '"image" is not valid base64', fid)
        try:  # header only: a frame that is no image or too large never takes the pending slot of a good one
            check_image_header(raw, self.limits)
            velocity = parse_velocity(msg.get("velocity"), bool(self.runtime.config.state_input))
        except FrameError as e:
            return await state.error(e.code, str(e), fid)
        if state.pending is not None:  # superseded before inference got to it
            state.session.dropped += 1
            self.totals["dropped"] += 1
        state.pending = (fid, raw, velocity, time.perf_counter())
        state.wake.set()

    async def _worker(self, state: _Conn) -> None:
        """Runs the session's newest pending frame, one at a time, until the connection closes."""
        loop = asyncio.get_running_loop()
        while True:
            await state.wake.wait()
            state.wake.clear()
            if state.closed:
                return
            if state.pending is None:
                continue
            fid, raw, velocity, t_in = state.pending
            state.pending = None
            state.busy = True
            try:
                reply = await loop.run_in_executor(self.executor, self._run, state.session, raw, velocity)
                reply["timing_ms"]["queue"] = 1000 * (time.perf_counter() - t_in) - reply["timing_ms"]["work"]
                self.totals["frames"] += 1
                await state.send({"type": "result", "id": fid, **reply, **_counters(state.session)})
            except FrameError as e:
                await state.error(e.code, str(e), fid)
            except ConnectionClosed:
                pass  # the robot left mid-frame: its result has nowhere to go
            except Exception as e:  # a bug must not take the server down: report it to this session only
                log.exception("inference failed")
                await state.error("internal", f"inference failed: {type(e).__name__}: {e}", fid)
            finally:
                state.busy = False
                state.idle_event.set()
            if state.pending is not None:
                state.wake.set()

    def _run(self, session: Session, raw: bytes, velocity: np.ndarray | None) -> dict:
        t0 = time.perf_counter()
        rgb = decode_image(raw, self.limits)
        t1 = time.perf_counter()
        reply = self.runtime.step(session, rgb, velocity)
        t2 = time.perf_counter()
        reply["timing_ms"] |= {"decode": 1000 * (t1 - t0), "work": 1000 * (t2 - t0)}
        return reply

    def count_error(self, state: _Conn) -> None:
        self.totals["errors"] += 1
        if state.session is not None:
            state.session.errors += 1


class _Conn:
    """Per-connection state: the session, its one pending frame, the worker's wake-up."""

    def __init__(self, ws: ServerConnection, server: Server) -> None:
        self.ws, self.server = ws, server
        self.session: Session | None = None
        self.pending: tuple | None = None  # (frame id, image bytes, velocity, arrival time): the newest frame only
        self.wake = asyncio.Event()
        self.idle_event = asyncio.Event()
        self.idle_event.set()
        self.busy = False
        self.closed = False

    async def idle(self) -> None:
        while self.busy:
            self.idle_event.clear()
            await self.idle_event.wait()

    async def send(self, payload: dict) -> None:
        try:
            await self.ws.send(json.dumps(payload))
        except ConnectionClosed:
            pass

    async def error(self, code: str, message: str, frame_id=None) -> None:
        self.server.count_error(self)
        await self.send({"type": "error", "code": code, "message": message, "id": frame_id})


def _counters(s: Session) -> dict:
    return {"session": s.id, "handled": s.handled, "dropped": s.dropped, "errors": s.errors}


async def run_server(server: Server, ready: asyncio.Event | None = None, stop: asyncio.Event | None = None) -> None:
    """Serves until ``stop`` is set (or forever). ``ready`` is set once the socket listens."""
    c = server.config
    async with serve(
        server.handle, c.host, c.port, process_request=server.process_request, max_size=c.max_message_bytes
    ) as ws_server:
        server.port = ws_server.sockets[0].getsockname()[1]  # the real port when 0 was asked
        log.info("refertrack-serve on ws://%s:%d (detector %s)", c.host, server.port, server.runtime.detector_spec)
        if ready is not None:
            ready.set()
        await (stop.wait() if stop is not None else asyncio.Future())


def build_parser() -> argparse.ArgumentParser:
    d = ServeConfig()
    ap = argparse.ArgumentParser(prog="refertrack-serve", description="ReferTrack WebSocket inference server")
    ap.add_argument("--policy.path", dest="policy_path", required=True, help="checkpoint directory (pretrained_model)")
    ap.add_argument(
        "--detector",
        default="auto",
        help="'auto' (the checkpoint's detector step, else the paper's yolo11x.pt), 'checkpoint', 'hog', 'yolo_evt', "
        "'yolo' or 'yolo:<weights>[@imgsz]'",
    )
    ap.add_argument("--device", default="cpu", help="torch device of the policy")
    ap.add_argument("--host", default=d.host, help="bind address (default loopback)")
    ap.add_argument("--port", type=int, default=d.port, help="TCP port (0 = any free one)")
    ap.add_argument("--token", default=d.token, help=f"shared secret clients send in the {TOKEN_HEADER} header")
    ap.add_argument("--max-message-bytes", type=int, default=d.max_message_bytes)
    ap.add_argument("--max-pixels", type=int, default=d.max_pixels)
    ap.add_argument("--max-side", type=int, default=d.max_side)
    return ap


def main(argv: list[str] | None = None) -> None:
    ap = build_parser()
    a = ap.parse_args(argv)
    if not 0 <= a.port <= 65535:
        ap.error(f"--port must be in [0, 65535], got {a.port}")
    for name in ("max_message_bytes", "max_pixels", "max_side"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.host not in ("127.0.0.1", "localhost", "::1") and not a.token:
        log.warning("binding %s without --token: anyone who can reach it can drive your robot", a.host)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    cfg = ServeConfig(a.host, a.port, a.token, a.max_message_bytes, a.max_pixels, a.max_side)
    try:
        runtime = Runtime(a.policy_path, a.detector, a.device)
    except (ValueError, FileNotFoundError, ImportError) as e:
        raise SystemExit(f"refertrack-serve: {e}") from None
    asyncio.run(run_server(Server(runtime, cfg)))


if __name__ == "__main__":
    main()


class ServerThread:
    """Runs a ``Server`` on its own event loop in a background thread (examples, tests, the load bench).

    with ServerThread(Server(runtime, ServeConfig(port=0))) as st:
        url = st.url
    """

    def __init__(self, server: Server) -> None:
        import threading

        self.server = server
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="refertrack-serve", daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def main() -> None:
            self._stop = asyncio.Event()
            ready = asyncio.Event()
            task = asyncio.create_task(run_server(self.server, ready, self._stop))
            await ready.wait()
            self._ready.set()
            await task

        try:
            self._loop.run_until_complete(main())
        except BaseException as e:  # surfaced by __enter__ when the socket never opened
            self._error = e
            self._ready.set()

    def __enter__(self) -> ServerThread:
        self._thread.start()
        self._ready.wait(timeout=60)
        if self._error is not None:
            raise RuntimeError(f"refertrack-serve did not start: {self._error}") from self._error
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.server.config.host}:{self.server.port}"

    def __exit__(self, *exc) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=30)
        self.server.executor.shutdown(wait=True)
