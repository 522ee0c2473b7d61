"""Aggregation of SR / TR / CR over a vector env, with a scripted controller that drives toward the true target."""

import numpy as np
import pytest

from lerobot_refertrack.sim import evaluate
from lerobot_refertrack.sim.config import EvtTrackEnvConfig


def drive_to_target(obs, vec):
    """Turns toward the ground-truth target and closes in to about 1.5 m, from each sub-env's sim state."""
    acts = []
    for s in vec.call("sim_state"):
        v = s.target.position - s.robot.position
        d = float(np.hypot(*v))
        bearing = (np.arctan2(v[1], v[0]) - s.robot.yaw + np.pi) % (2 * np.pi) - np.pi
        vx = float(np.clip(2.0 * (d - 1.5), -0.5, 1.5)) * max(0.0, float(np.cos(bearing)))
        acts.append([vx, 0.0, float(np.clip(2.5 * bearing, -1.5, 1.5))])
    return np.array(acts, np.float32)


def test_scripted_policy_is_aggregated_per_episode():
    cfg = EvtTrackEnvConfig(task="STT", image_size=96, episode_length=40)
    vec = cfg.create_envs(2)["evt_track"][0]
    try:
        finals = evaluate.run_callable(vec, drive_to_target, n_episodes=3, start_seed=0)
    finally:
        vec.close()
    assert [f["seed"] for f in finals] == [0, 1, 2]
    assert all(1 <= f["steps"] <= 40 and f["end_reason"] for f in finals)
    res = evaluate.aggregate(finals)
    assert res.episodes == 3
    assert res.tr == pytest.approx(100 * np.mean([f["tr"] for f in finals]))
    assert res.sr == pytest.approx(100 * np.mean([f["sr"] for f in finals]))
    assert res.tr > 20.0  # the scripted follower really follows for part of each short episode
    # standing still scores lower tracking than driving after the target
    vec = cfg.create_envs(1)["evt_track"][0]
    try:
        idle = evaluate.run_callable(vec, lambda o, v: np.zeros((1, 3), np.float32), n_episodes=3, start_seed=0)
    finally:
        vec.close()
    assert evaluate.aggregate(idle).tr < res.tr
    # the clipped action components are counted per episode: the follower stays in the limits, a runaway does not
    assert all(f["action_clipped"] == 0 for f in idle)
    vec = cfg.create_envs(1)["evt_track"][0]
    try:
        fast = evaluate.run_callable(vec, lambda o, v: np.full((1, 3), 9.0, np.float32), n_episodes=1, start_seed=0)
    finally:
        vec.close()
    assert fast[0]["action_clipped"] == 3 * fast[0]["steps"]  # every component of every step beyond its limit


def test_suite_mode_maps_reset_seeds_to_suite_episodes():
    from lerobot_refertrack.sim.episodes import load_suite

    cfg = EvtTrackEnvConfig(task="DT", image_size=96)
    vec = cfg.create_envs(2)["evt_track"][0]
    try:
        vec.reset(seed=[0, 101])
        texts = vec.call("task_description")
    finally:
        vec.close()
    eps = load_suite("DT")["episodes"]
    assert list(texts) == [eps[0]["instruction"], eps[1]["instruction"]]


def test_new_rollout_option_matches_lerobot():
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION

    assert evaluate.NEW_ROLLOUT_OPTION == NEW_ROLLOUT_OPTION


def test_unknown_split_is_refused(capsys):
    with pytest.raises(ValueError, match="unknown evt_track split"):
        EvtTrackEnvConfig(task="XT")
    with pytest.raises(ValueError, match="too small"):
        EvtTrackEnvConfig(task="DT", image_size=32)
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--policy-path", "x", "--splits", "STT,QQ"])
    assert e.value.code == 2 and "unknown splits" in capsys.readouterr().err


def test_evaluation_uses_the_sim_detector_unless_gt_is_asked():
    assert EvtTrackEnvConfig().detector == "sim"
    assert evaluate.parse_args(["--baseline", "zero"]).detector == "sim"
    args = evaluate.parse_args(["--baseline", "zero", "--detector", "gt"])
    assert args.detector == "gt" and "gt detector" in args.method


def test_vector_env_final_info_carries_the_episode_metrics():
    cfg = EvtTrackEnvConfig(task="DT", image_size=96, episode_length=3)
    vec = cfg.create_envs(2)["evt_track"][0]
    try:
        vec.reset(seed=[0, 1], options={evaluate.NEW_ROLLOUT_OPTION: True})
        for _ in range(3):
            _, _, term, trunc, info = vec.step(np.zeros((2, 3), np.float32))
        assert (term | trunc).all()
        final = info["final_info"]  # as lerobot's rollout reads it with AutoresetMode.SAME_STEP
        assert final["is_success"].shape == (2,) and final["_is_success"].all()
        for key in ("sr", "tr", "cr"):
            assert final[key].shape == (2,) and ((final[key] >= 0) & (final[key] <= 1)).all()
        assert list(final["end_reason"]) == ["max_steps", "max_steps"]
    finally:
        vec.close()
