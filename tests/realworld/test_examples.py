"""``examples/``: each script runs; driving the sim over the server equals ``refertrack-eval`` on the same seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from rw_helpers import SMALL

from lerobot_refertrack.robot.lekiwi import LEKIWI_ACTION_KEYS
from lerobot_refertrack.serve.checkpoint import write_tiny_checkpoint
from lerobot_refertrack.sim.evaluate import eval_lerobot_policy

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def moving_checkpoint(tmp_path_factory):
    """An untrained checkpoint that never stops on <NO_EXIST>, so its random waypoints move the robot."""
    path = tmp_path_factory.mktemp("ckpt") / "model"
    return str(write_tiny_checkpoint(path, "hog", 64, 4, fallback_stop=False, **SMALL))


def test_drive_over_server_matches_refertrack_eval(moving_checkpoint, tmp_path):
    drive = _example("drive_sim_over_server")
    out = tmp_path / "drive.json"
    args = ["--policy-path", moving_checkpoint, "--split", "DT", "--n-episodes", "2", "--image-size", "64"]
    over_server = drive.main(args + ["--episode-length", "12", "--encoding", "png", "--output", str(out)])
    evaluated = eval_lerobot_policy(
        moving_checkpoint, ["DT"], 64, 2, 1, "cpu", episode_length=12, pixel_detector="hog"
    )["DT"][1]
    assert json.loads(out.read_text()) == over_server
    for a, b in zip(over_server, evaluated, strict=True):
        assert a["seed"] == b["seed"]
        assert (a["sr"], a["tr"], a["cr"], a["steps"]) == (b["sr"], b["tr"], b["cr"], b["steps"])


def test_drive_over_server_with_jpeg_and_pure_pursuit(moving_checkpoint):
    drive = _example("drive_sim_over_server")
    res = drive.main(
        [
            "--policy-path",
            moving_checkpoint,
            "--n-episodes",
            "1",
            "--image-size",
            "64",
            "--episode-length",
            "5",
            "--controller",
            "pure_pursuit",
        ]
    )
    assert len(res) == 1 and res[0]["steps"] == 5 and res[0]["median_server_ms"] > 0


def test_lekiwi_walkthrough(moving_checkpoint):
    action = _example("lekiwi_walkthrough").main(["--policy-path", moving_checkpoint])
    assert tuple(action) == LEKIWI_ACTION_KEYS
    assert abs(action["theta.vel"]) <= 90.0 and abs(action["x.vel"]) <= 0.3


@pytest.mark.slow  # two lerobot-record runs (~25 s each)
def test_record_with_oracle_example(tmp_path):
    from lerobot.datasets import LeRobotDataset

    root = _example("record_with_oracle").main(
        ["--root", str(tmp_path / "demo"), "--seeds", "0", "1", "--steps", "10", "--image-size", "64"]
    )
    ds = LeRobotDataset("local/evt_track_oracle_demo", root=root)
    assert ds.num_episodes == 2 and len(ds.meta.tasks) == 2  # one instruction per simulator episode


@pytest.mark.slow  # one lerobot-rollout run (~25 s)
def test_rollout_example(moving_checkpoint, tmp_path):
    lines = _example("rollout_sim").main(
        [
            "--policy-path",
            moving_checkpoint,
            "--steps",
            "5",
            "--image-size",
            "64",
            "--duration",
            "8",
            "--metrics",
            str(tmp_path / "episodes.jsonl"),
        ]
    )
    assert lines and lines[0]["seed"] == 0
