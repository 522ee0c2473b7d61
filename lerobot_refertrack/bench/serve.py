"""``refertrack-bench serve``: load and faults against ``refertrack-serve`` on loopback (bounded in time).

The server runs as its own process (so its memory is its own) with an untrained tiny checkpoint and the HOG detector;
``--clients`` clients stream JPEG simulator renders at ``--hz`` for ``--seconds`` each. Two scenarios:
- ``load``: every client well behaved;
- ``faults``: the same, but client 0 sends garbage between its frames (malformed JSON, bytes that are not an image,
  an oversized image, binary messages) and client 1 drops its connection at random moments and reconnects.
Reported: end-to-end latency p50 / p99 of handled frames (send to result), frames dropped as stale by the server,
error replies (by the well-behaved clients / in all), server RSS before and after, and the checks: the server is alive,
no well-behaved client got an error, every result belongs to its own session (session id, instruction, consecutive
step counts), and RSS after is within 10% of before.

    refertrack-bench serve --clients 8 --hz 30 --seconds 20
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil

from lerobot_refertrack.serve.client import encode_frame
from lerobot_refertrack.serve.server import TOKEN_HEADER

INSTRUCTIONS = [f"Follow the person number {i} in a red top." for i in range(64)]


@dataclass
class ClientStats:
    sent: int = 0
    results: int = 0
    errors: int = 0
    dropped: int = 0
    latencies_ms: list = field(default_factory=list)
    isolation_violations: int = 0
    reconnects: int = 0


def sim_frames(n: int, size: int) -> list[bytes]:
    """JPEGs of ``n`` evt_track renders (people in view) to stream."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401
    from lerobot_refertrack.sim import GYM_NAMESPACE

    env = gym.make(f"{GYM_NAMESPACE}/DT", image_size=size, suite="val", render_mode=None)
    out = []
    obs, _ = env.reset(seed=0)
    for t in range(n):
        out.append(encode_frame(obs["pixels"]["front"], "jpeg", 90))
        obs, *_ = env.step(np.array([0.3, 0.0, 0.2 * np.sin(t / 5)]))
    env.close()
    return out


def garbage_messages(rng: random.Random) -> str | bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return "{not json at all"
    if kind == 1:
        return json.dumps({"type": "frame", "id": -1, "image": base64.b64encode(os.urandom(512)).decode()})
    if kind == 2:
        big = encode_frame(np.zeros((1200, 1200, 3), np.uint8), "png")  # over max_pixels of the bench server
        return json.dumps({"type": "frame", "id": -2, "image": base64.b64encode(big).decode()})
    return os.urandom(64)


async def run_client(
    idx: int, url: str, token: str, frames: list[bytes], hz: float, seconds: float, role: str, seed: int
) -> ClientStats:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    st = ClientStats()
    rng = random.Random(seed)
    deadline = time.perf_counter() + seconds
    frame_b64 = [base64.b64encode(f).decode() for f in frames]
    while time.perf_counter() < deadline:
        instruction = INSTRUCTIONS[(idx * 7 + st.reconnects) % len(INSTRUCTIONS)]
        sent_at: dict[int, float] = {}
        expect = {"session": None, "step": 0}
        drop_at = time.perf_counter() + rng.uniform(1.0, 4.0) if role == "disconnect" else float("inf")
        try:
            async with connect(url, additional_headers={TOKEN_HEADER: token}, max_size=None) as ws:
                await ws.send(json.dumps({"type": "reset", "instruction": instruction}))
                ready = json.loads(await ws.recv())
                expect["session"] = ready["session"]

                async def reader(ws=ws, sent_at=sent_at, expect=expect, instruction=instruction) -> None:
                    async for raw in ws:
                        msg = json.loads(raw)
                        if msg["type"] == "error":
                            if msg.get("id") not in (-1, -2, None) or role != "garbage":
                                st.errors += 1
                            continue
                        if msg["type"] != "result":
                            continue
                        st.results += 1
                        st.latencies_ms.append(
                            1000 * (time.perf_counter() - sent_at.pop(msg["id"], time.perf_counter()))
                        )
                        st.dropped = msg["dropped"]
                        ok = (
                            msg["session"] == expect["session"]
                            and msg["instruction"] == instruction
                            and msg["step"] == expect["step"] + 1
                        )
                        st.isolation_violations += int(not ok)
                        expect["step"] = msg["step"]

                task = asyncio.create_task(reader())
                fid = 0
                while time.perf_counter() < min(deadline, drop_at):
                    t0 = time.perf_counter()
                    fid += 1
                    sent_at[fid] = t0
                    await ws.send(
                        json.dumps(
                            {
                                "type": "frame",
                                "id": fid,
                                "image": frame_b64[fid % len(frame_b64)],
                                "velocity": [0.0] * 3,
                            }
                        )
                    )
                    st.sent += 1
                    if role == "garbage":
                        await ws.send(garbage_messages(rng))
                    await asyncio.sleep(max(0.0, 1.0 / hz - (time.perf_counter() - t0)))
                if drop_at < deadline:  # vanish mid-stream, without a closing handshake
                    ws.transport.abort()
                    st.reconnects += 1
                else:
                    await asyncio.sleep(1.0)  # let the last results arrive
                task.cancel()
        except ConnectionClosed:
            pass
    return st


def rss_mb(pid: int) -> float:
    return psutil.Process(pid).memory_info().rss / 1e6


def health(url: str) -> dict:
    return json.loads(urllib.request.urlopen(url.replace("ws://", "http://") + "/health", timeout=10).read())


def run_scenario(url, token, frames, clients, hz, seconds, faults: bool) -> list[ClientStats]:
    roles = ["normal"] * clients
    if faults:
        roles[0] = "garbage"
        roles[1] = "disconnect"

    async def all_clients():
        return await asyncio.gather(
            *(run_client(i, url, token, frames, hz, seconds, roles[i], seed=i) for i in range(clients))
        )

    return list(asyncio.run(all_clients())), roles


def start_server(ckpt: Path, port: int, token: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "lerobot_refertrack.serve.server", f"--policy.path={ckpt}", "--port", str(port)]
    cmd += ["--token", token, "--max-pixels", str(640 * 480)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"ws://127.0.0.1:{port}"
    for _ in range(240):
        try:
            health(url)
            return proc
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(f"refertrack-serve exited: {proc.stderr.read()[-2000:]}") from None
            time.sleep(0.5)
    proc.kill()
    raise RuntimeError("refertrack-serve did not answer /health within 120 s")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="refertrack-bench serve", description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--port", type=int, default=8799)
    a = ap.parse_args(argv)
    if a.clients < 2 or a.hz <= 0 or a.seconds <= 0:
        ap.error(
            f"--clients must be >= 2 (faults use two), --hz and --seconds > 0; got {a.clients}, {a.hz}, {a.seconds}"
        )
    from lerobot_refertrack.serve.checkpoint import write_tiny_checkpoint

    token = "bench-" + os.urandom(8).hex()
    frames = sim_frames(30, a.image_size)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = write_tiny_checkpoint(Path(tmp) / "tiny", detector="hog", image_size=a.image_size)
        proc = start_server(ckpt, a.port, token)
        url = f"ws://127.0.0.1:{a.port}"
        try:
            run_scenario(url, token, frames, 1, 5.0, 2.0, False)  # warm-up: first allocations, lazy imports
            time.sleep(1.0)
            for name, faults in (("load", False), ("faults", True)):
                before = rss_mb(proc.pid)
                stats, roles = run_scenario(url, token, frames, a.clients, a.hz, a.seconds, faults)
                time.sleep(2.0)
                after = rss_mb(proc.pid)
                h = health(url)
                good = [s for s, r in zip(stats, roles) if r == "normal"]
                lat = np.concatenate([np.array(s.latencies_ms) for s in good if s.latencies_ms] or [np.zeros(1)])
                out[name] = {
                    "sent": sum(s.sent for s in stats),
                    "handled": sum(s.results for s in stats),
                    "dropped": sum(s.dropped for s in stats),
                    "errors_good_clients": sum(s.errors for s in good),
                    "errors_server_total": h["errors"],
                    "p50_ms": float(np.percentile(lat, 50)),
                    "p99_ms": float(np.percentile(lat, 99)),
                    "rss_before_mb": before,
                    "rss_after_mb": after,
                    "alive": proc.poll() is None and h["status"] == "ok",
                    "isolation_violations": sum(s.isolation_violations for s in stats),
                    "reconnects": sum(s.reconnects for s in stats),
                    "sessions_left": h["sessions"],
                }
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    print(f"{a.clients} clients x {a.hz:g} Hz x {a.seconds:g} s, {a.image_size} px JPEG renders, tiny checkpoint + HOG")
    print(
        "| scenario | frames sent | handled | dropped stale | errors (good clients / server total) | p50 ms | "
        "p99 ms | RSS before -> after (MB) | checks |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in out.items():
        checks = [
            "alive" if r["alive"] else "CRASHED",
            "sessions apart" if r["isolation_violations"] == 0 else f"{r['isolation_violations']} CROSS-SESSION",
            "memory ok" if r["rss_after_mb"] <= 1.1 * r["rss_before_mb"] else "MEMORY GREW >10%",
        ]
        extra = f", {r['reconnects']} reconnects" if r["reconnects"] else ""
        print(
            f"| {name} | {r['sent']} | {r['handled']} | {r['dropped']} | {r['errors_good_clients']} / "
            f"{r['errors_server_total']} | {r['p50_ms']:.0f} | {r['p99_ms']:.0f} | {r['rss_before_mb']:.0f} -> "
            f"{r['rss_after_mb']:.0f} | {', '.join(checks)}{extra} |"
        )
    return out


if __name__ == "__main__":
    main()
