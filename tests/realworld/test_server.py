"""``refertrack-serve`` on loopback: replies, latest-frame-only, sessions apart, and every kind of bad input."""

from __future__ import annotations

import base64
import json
import threading
import time
import urllib.request

import numpy as np
import pytest
from rw_helpers import small_checkpoint
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from lerobot_refertrack.serve.client import RefertrackClient, ServerError, encode_frame
from lerobot_refertrack.serve.runtime import Runtime
from lerobot_refertrack.serve.server import TOKEN_HEADER, ServeConfig, Server, ServerThread

TOKEN = "test-secret"
MAX_BYTES = 300_000
V = [0.5, 0.0, 0.1]  # the measured velocity every frame carries (the tiny preset's state_input reads it)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    ckpt = small_checkpoint(tmp_path_factory.mktemp("ckpt") / "model", detector="hog")
    cfg = ServeConfig(port=0, token=TOKEN, max_message_bytes=MAX_BYTES, max_pixels=200 * 200, max_side=400)
    with ServerThread(Server(Runtime(str(ckpt)), cfg)) as st:
        yield st


def _frame(seed: int, size: int = 64) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)


def _raw(server):
    return connect(server.url, additional_headers={TOKEN_HEADER: TOKEN})  # used in a with block


def _ask(ws, payload) -> dict:
    ws.send(payload if isinstance(payload, (str, bytes)) else json.dumps(payload))
    return json.loads(ws.recv(timeout=30))


def test_health_endpoint(server):
    body = json.loads(urllib.request.urlopen(server.url.replace("ws://", "http://") + "/health", timeout=10).read())
    assert body["status"] == "ok" and body["detector"] == "hog" and body["num_slots"] == 4


def test_a_frame_gets_waypoints_command_slot_box_track_and_timings(server):
    with RefertrackClient(server.url, token=TOKEN) as cli:
        ready = cli.reset("Follow the person in a red top.")
        assert ready["type"] == "ready" and ready["num_slots"] == 4
        r = cli.step(_frame(0), velocity=V)
        assert r["type"] == "result" and r["step"] == 1 and r["memory_steps"] == 1
        assert np.array(r["waypoints"]).shape == (8, 3)
        assert set(r["command"]) == {"x.vel", "y.vel", "omega.vel"}
        assert 0 <= r["slot"] <= 4 and r["no_exist"] == (r["slot"] == 4)
        assert (r["box"] is None) == r["no_exist"] and isinstance(r["track_id"], int)
        assert {"decode", "detect", "policy", "queue", "work"} <= set(r["timing_ms"])
        r2 = cli.step(_frame(1), encoding="png", velocity=V)
        assert r2["step"] == 2


def test_only_the_newest_pending_frame_is_kept(server):
    with RefertrackClient(server.url, token=TOKEN) as cli:
        cli.reset("Follow the man")
        ids = [cli.send_frame(_frame(i), velocity=V) for i in range(8)]  # a burst while the first is in inference
        results = []
        while not results or results[-1]["id"] != ids[-1]:
            msg = cli.receive()
            assert msg["type"] == "result", msg
            results.append(msg)
        assert len(results) < len(ids)  # some were superseded
        assert results[-1]["dropped"] == len(ids) - len(results) >= 1
        assert [r["step"] for r in results] == list(range(1, len(results) + 1))


def test_sessions_never_share_state(server):
    seq = [_frame(10 + i) for i in range(4)]
    with RefertrackClient(server.url, token=TOKEN) as a, RefertrackClient(server.url, token=TOKEN) as b:
        a.reset("Follow the woman in a blue jacket.")
        b.reset("Track the man with a cap.")
        out_a = []
        for i, f in enumerate(seq):  # b's frames interleave with a's
            out_a.append(a.step(f, velocity=V))
            rb = b.step(_frame(100 + i), velocity=V)
            assert rb["step"] == i + 1 and rb["session"] != out_a[-1]["session"]
    with RefertrackClient(server.url, token=TOKEN) as c:  # a alone, afterwards, on a fresh session
        c.reset("Follow the woman in a blue jacket.")
        out_c = [c.step(f, velocity=V) for f in seq]
    for ra, rc in zip(out_a, out_c):
        assert ra["waypoints"] == rc["waypoints"] and ra["slot"] == rc["slot"] and ra["step"] == rc["step"]


def test_bad_messages_get_clear_errors_and_the_connection_lives(server):
    with _raw(server) as ws:
        assert _ask(ws, "{not json")["code"] == "bad_json"
        assert _ask(ws, "[1, 2]")["code"] == "bad_message"
        assert _ask(ws, {"type": "dance"})["code"] == "bad_message"
        assert _ask(ws, b"\xff\xd8 raw bytes")["code"] == "bad_message"
        assert _ask(ws, {"type": "frame", "id": 1, "image": "aaaa"})["code"] == "no_session"
        assert _ask(ws, {"type": "reset"})["code"] == "missing_instruction"
        assert _ask(ws, {"type": "reset", "instruction": "  "})["code"] == "missing_instruction"
        assert _ask(ws, {"type": "reset", "instruction": "Follow the man"})["type"] == "ready"
        assert _ask(ws, {"type": "frame", "id": 2})["code"] == "missing_image"
        assert _ask(ws, {"type": "frame", "id": 3, "image": "%%%"})["code"] == "bad_image"
        garbage = base64.b64encode(b"this is not an image at all").decode()
        err = _ask(ws, {"type": "frame", "id": 4, "image": garbage})
        assert err["code"] == "bad_image" and err["id"] == 4 and "not a JPEG or PNG" in err["message"]
        big = base64.b64encode(encode_frame(np.zeros((300, 300, 3), np.uint8), "png")).decode()
        err = _ask(ws, {"type": "frame", "id": 5, "image": big})
        assert err["code"] == "image_too_large" and "300x300" in err["message"]
        other = {"type": "frame", "id": 6, "image": garbage, "instruction": "Track someone else"}
        assert _ask(ws, other)["code"] == "instruction_changed"
        ok = base64.b64encode(encode_frame(_frame(0))).decode()
        err = _ask(ws, {"type": "frame", "id": 8, "image": ok})
        assert err["code"] == "missing_velocity" and "velocity" in err["message"]
        for bad in ([1.0, 2.0], [1.0, "x", 0.0], [0.0, float("nan"), 0.0], "fast"):
            err = _ask(ws, {"type": "frame", "id": 9, "image": ok, "velocity": bad})
            assert err["code"] == "bad_velocity" and "three finite numbers" in err["message"]
        reply = _ask(ws, {"type": "frame", "id": 7, "image": ok, "velocity": V})
        assert reply["type"] == "result" and reply["errors"] >= 4


def test_wrong_or_missing_token_is_refused(server):
    with pytest.raises(ServerError, match="wrong token"):
        RefertrackClient(server.url, token="guess")
    with pytest.raises(ServerError, match="missing token"):
        RefertrackClient(server.url)


def test_an_oversized_message_closes_only_that_connection(server):
    with _raw(server) as ws:
        ws.send(json.dumps({"type": "frame", "id": 1, "image": "A" * (MAX_BYTES + 10)}))
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=10)
        assert info.value.rcvd.code == 1009  # "message too big"
    with RefertrackClient(server.url, token=TOKEN) as cli:
        cli.reset("Follow the man")
        assert cli.step(_frame(0), velocity=V)["type"] == "result"


def test_a_disconnect_mid_frame_harms_no_one(server):
    before = json.loads(urllib.request.urlopen(server.url.replace("ws://", "http://") + "/health").read())
    for _ in range(3):
        cli = RefertrackClient(server.url, token=TOKEN)
        cli.reset("Follow the man")
        cli.send_frame(_frame(0), velocity=V)
        cli.ws.socket.close()  # gone without a closing handshake, while its frame is in inference
    done = threading.Event()

    def other():
        with RefertrackClient(server.url, token=TOKEN) as c:
            c.reset("Follow the woman")
            assert c.step(_frame(1), velocity=V)["type"] == "result"
            done.set()

    t = threading.Thread(target=other)
    t.start()
    t.join(timeout=60)
    assert done.is_set()
    time.sleep(0.5)
    after = json.loads(urllib.request.urlopen(server.url.replace("ws://", "http://") + "/health").read())
    assert after["status"] == "ok" and after["sessions"] <= before["sessions"]


def test_cli_errors_name_the_value(tmp_path, capsys):
    from lerobot_refertrack.serve.server import main

    with pytest.raises(SystemExit, match="no config.json there"):
        main(["--policy.path", str(tmp_path / "missing")])
    with pytest.raises(SystemExit) as info:
        main(["--policy.path", str(tmp_path), "--port", "70000"])
    assert info.value.code == 2 and "--port must be in [0, 65535], got 70000" in capsys.readouterr().err
    ckpt = small_checkpoint(tmp_path / "ckpt", detector="none")
    with pytest.raises(SystemExit, match="has no detector step"):
        main(["--policy.path", str(ckpt), "--detector", "checkpoint"])
    with pytest.raises(SystemExit, match="yolo11x.pt' not found on disk|needs ultralytics"):
        main(["--policy.path", str(ckpt)])  # auto: no step in the checkpoint -> the paper's YOLO11x
    with pytest.raises(SystemExit, match="--detector must be 'auto', 'checkpoint' or a pixel detector"):
        main(["--policy.path", str(ckpt), "--detector", "ssd"])
