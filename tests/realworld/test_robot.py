"""The simulated robot and the oracle teleoperator as LeRobot devices, the LeKiwi mapping, and LeRobot's own loops."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot.robots import make_robot_from_config
from lerobot.teleoperators import make_teleoperator_from_config
from rw_helpers import small_checkpoint

from lerobot_refertrack.robot import EvtTrackOracle, EvtTrackOracleConfig, EvtTrackRobot, EvtTrackRobotConfig
from lerobot_refertrack.robot.lekiwi import LEKIWI_ACTION_KEYS, LEKIWI_ARM_KEYS, from_lekiwi_state, to_lekiwi_action

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_lerobot_builds_both_devices_from_their_configs(tmp_path):
    robot = make_robot_from_config(EvtTrackRobotConfig(image_size=64, metrics_path=tmp_path / "m.jsonl"))
    teleop = make_teleoperator_from_config(EvtTrackOracleConfig())
    assert isinstance(robot, EvtTrackRobot) and isinstance(teleop, EvtTrackOracle)
    assert robot.observation_features == {"front": (64, 64, 3), "x.vel": float, "y.vel": float, "omega.vel": float}
    assert list(robot.action_features) == ["x.vel", "y.vel", "omega.vel"]
    assert len(robot.cameras) == 1


def test_oracle_drives_the_robot_and_episodes_are_scored(tmp_path):
    metrics = tmp_path / "episodes.jsonl"
    robot = EvtTrackRobot(
        EvtTrackRobotConfig(image_size=64, max_episode_steps=6, num_episodes=2, seed=3, metrics_path=metrics)
    )
    teleop = EvtTrackOracle(EvtTrackOracleConfig())
    with pytest.raises(ConnectionError, match="no evt_track_robot is connected"):
        teleop.connect()
        teleop.get_action()
    robot.connect()
    try:
        for _ in range(15):
            obs = robot.get_observation()
            assert obs["front"].shape == (64, 64, 3) and obs["front"].dtype == np.uint8
            sent = robot.send_action(teleop.get_action())
            assert set(sent) == {"x.vel", "y.vel", "omega.vel"}
        assert robot.finished  # 2 episodes of 6 steps, then it holds still
        with pytest.raises(ValueError, match="action lacks"):
            robot.send_action({"x.vel": 0.0})
    finally:
        robot.disconnect()
    lines = [json.loads(x) for x in metrics.read_text().splitlines()]
    assert [ln["seed"] for ln in lines] == [3, 4]
    assert all({"sr", "tr", "cr", "instruction"} <= set(ln) for ln in lines)
    assert all(ln["steps"] == 6 and ln["end_reason"] == "max_steps" for ln in lines)


def test_robot_config_errors():
    with pytest.raises(ValueError, match="--robot.split='XX'"):
        EvtTrackRobotConfig(split="XX")
    with pytest.raises(ValueError, match="image_size=16"):
        EvtTrackRobotConfig(image_size=16)


def test_lekiwi_mapping_units_and_arm_hold():
    arm = {k: float(i) for i, k in enumerate(LEKIWI_ARM_KEYS)}
    out = to_lekiwi_action({"x.vel": 0.2, "y.vel": -0.1, "omega.vel": 0.5}, arm)
    assert tuple(out) == LEKIWI_ACTION_KEYS and len(out) == 9
    assert out["theta.vel"] == pytest.approx(math.degrees(0.5))  # rad/s -> deg/s
    assert out["x.vel"] == 0.2 and out["y.vel"] == -0.1
    assert all(out[k] == arm[k] for k in LEKIWI_ARM_KEYS)  # the arm holds its last position
    fast = to_lekiwi_action({"x.vel": 3.0, "y.vel": 0.0, "omega.vel": -10.0}, arm)
    assert fast["x.vel"] == 0.3 and fast["theta.vel"] == -90.0
    assert from_lekiwi_state({"x.vel": 0.1, "y.vel": 0.0, "theta.vel": 180.0})["omega.vel"] == pytest.approx(math.pi)
    with pytest.raises(ValueError, match="theta.vel"):
        to_lekiwi_action({"x.vel": 0, "y.vel": 0, "omega.vel": 0, "theta.vel": 3}, arm)
    with pytest.raises(ValueError, match="arm_hold lacks"):
        to_lekiwi_action({"x.vel": 0, "y.vel": 0, "omega.vel": 0}, {})
    with pytest.raises(ValueError, match="finite"):
        to_lekiwi_action({"x.vel": float("nan"), "y.vel": 0, "omega.vel": 0}, arm)


def test_lerobot_record_with_the_oracle(tmp_path):
    """``lerobot-record`` records oracle demonstrations through LeRobot's own loop, no flag for the plugin."""
    root, metrics = tmp_path / "demo", tmp_path / "episodes.jsonl"
    cmd = [
        str(BIN / "lerobot-record"),
        "--robot.type=evt_track_robot",
        "--robot.image_size=64",
        "--robot.max_episode_steps=10",
        f"--robot.metrics_path={metrics}",
        "--teleop.type=evt_track_oracle",
        "--dataset.repo_id=local/evt_track_oracle_demo",
        f"--dataset.root={root}",
        "--dataset.single_task=Stay behind the one wearing an orange long-sleeve top carrying a backpack.",
        "--dataset.fps=10",
        "--dataset.episode_time_s=1",
        "--dataset.reset_time_s=0",
        "--dataset.num_episodes=1",
        "--dataset.video=false",
        "--dataset.push_to_hub=false",
        "--play_sounds=false",
    ]
    res = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("local/evt_track_oracle_demo", root=root)
    assert ds.num_episodes == 1 and ds.num_frames >= 5
    assert ds.features["action"]["names"] == ["x.vel", "y.vel", "omega.vel"]
    assert ds.features["observation.images.front"]["shape"] == (64, 64, 3)
    assert np.abs(np.stack([ds[i]["action"].numpy() for i in range(len(ds))])).sum() > 0  # the oracle moved it
    assert metrics.read_text().strip()  # the episode was scored


def test_lerobot_rollout_runs_a_checkpoint_from_pixels(tmp_path):
    """``lerobot-rollout`` runs a checkpoint in LeRobot's control loop; the catalog comes from its detector step."""
    ckpt = small_checkpoint(tmp_path / "ckpt", detector="hog")
    metrics = tmp_path / "episodes.jsonl"
    cmd = [
        str(BIN / "lerobot-rollout"),
        "--robot.type=evt_track_robot",
        "--robot.image_size=64",
        "--robot.max_episode_steps=4",
        f"--robot.metrics_path={metrics}",
        f"--policy.path={ckpt}",
        "--task=Stay behind the one wearing an orange long-sleeve top carrying a backpack.",
        "--duration=5",
        "--fps=10",
        "--device=cpu",
        "--play_sounds=false",
    ]
    res = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Rollout finished" in res.stderr + res.stdout
    lines = [json.loads(x) for x in metrics.read_text().splitlines()]
    assert lines and lines[0]["steps"] >= 1 and "tr" in lines[0]


def test_the_distribution_registers_robot_and_teleoperator():
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig

    import lerobot_policy_refertrack  # noqa: F401  (what LeRobot's plugin discovery imports)

    assert "evt_track_robot" in RobotConfig.get_known_choices()
    assert "evt_track_oracle" in TeleoperatorConfig.get_known_choices()
