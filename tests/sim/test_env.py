"""The gym env: check_env, determinism, the state API, bad input, LeRobot's preprocessing and vector envs."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_refertrack import schema
from lerobot_refertrack.sim.env import EvtTrackEnv


def test_check_env_passes(make_env):
    env = make_env("DT", suite=None)
    check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("split", ["STT", "DT", "AT"])
def test_check_env_passes_on_every_val_suite(make_env, split):
    """reset(seed=123) then reset() is deterministic with a suite too (the cursor follows the last seed)."""
    env = make_env(split, suite="val")
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=7)
    env.reset()
    from lerobot_refertrack.sim.episodes import load_suite

    assert env.unwrapped.episode.seed == load_suite(split)["episodes"][8]["seed"]


def test_the_target_walks_on_with_the_robot_close_and_far_distractors_wait(make_env):
    env = make_env("DT", suite="val")
    env.reset(seed=1)
    u = env.unwrapped
    start = u.humans[0].position.copy()
    far0 = {h.id: h.position.copy() for h in u.humans[1:]}
    for _ in range(15):  # the robot stands still, 1.6-2.6 m behind: the target walks away regardless
        env.step(np.zeros(3, np.float32))
    assert np.hypot(*(u.humans[0].position - start)) > 0.5
    radius = u.cfg.humans.distractor_active_m
    for h in u.humans[1:]:
        near = min(np.hypot(*(h.position - u.robot_xy)), np.hypot(*(h.position - u.humans[0].position)))
        if near > radius + 1.0 and h.status == "waiting":
            assert np.allclose(h.position, far0[h.id])  # far from the action: it stood and waited


def test_the_robot_backs_up_as_fast_as_it_drives_forward(make_env):
    env = make_env("STT", suite=None)
    env.reset(seed=0)
    s = env.unwrapped.sim_state()
    assert s.limits.min_vx == -s.limits.max_velocity[0]
    cfg = env.unwrapped.cfg
    _, _, _, _, info = env.step(np.array([cfg.min_vx, 0.0, 0.0], np.float32))
    robot = env.unwrapped.sim_state().robot
    assert info["action_clipped"] == 0 and robot.command[0] == pytest.approx(cfg.min_vx)
    if not info["blocked"]:  # one step of the acceleration limit (10 m/s^2: -1 m/s; a few steps more reach a wall)
        assert robot.velocity[0] == pytest.approx(max(cfg.min_vx, -cfg.max_acc[0] * cfg.dt))


def test_seeded_reset_gives_the_same_frames(make_env):
    env = make_env("DT", suite=None)
    frames = []
    for _ in range(2):
        obs, _ = env.reset(seed=123)
        seq = [obs["pixels"]["front"].copy()]
        for _ in range(5):
            obs, *_ = env.step(np.array([0.6, 0.1, 0.3], np.float32))
            seq.append(obs["pixels"]["front"].copy())
        frames.append(np.stack(seq))
    assert np.array_equal(frames[0], frames[1])
    other, _ = env.reset(seed=124)
    assert not np.array_equal(other["pixels"]["front"], frames[0][0])


def test_state_api_describes_the_episode(make_env):
    env = make_env("DT", suite=None)
    env.reset(seed=7)
    s = env.unwrapped.sim_state()
    assert s.dt == pytest.approx(0.1)
    assert sum(h.is_target for h in s.humans) == 1 and s.target.is_target
    assert 2 <= len(s.humans) <= 8
    # the robot starts in free space, about 2-3 m behind the target, facing it
    assert s.grid.is_free(s.robot.position, s.robot_radius)
    d = np.hypot(*(s.target.position - s.robot.position))
    assert 2.0 < d < 3.0
    rc = s.grid.world_to_cell(s.robot.position)
    assert np.allclose(s.grid.cell_to_world(rc), s.robot.position, atol=s.grid.resolution)
    assert not s.grid.is_free(np.array([-1.0, -1.0]))  # off the grid counts as occupied
    assert s.limits.max_velocity.shape == (3,) and s.limits.min_vx < 0
    # a step moves the robot forward and the measured velocity follows the command under the acceleration limit
    env.step(np.array([1.0, 0.0, 0.0], np.float32))
    s2 = env.unwrapped.sim_state()
    assert s2.robot.velocity[0] == pytest.approx(min(1.0, s.limits.max_acceleration[0] * s.dt))
    assert s2.step == 1
    assert s2.target.remaining_route.shape[1] == 2


def test_nan_action_raises_and_out_of_range_is_clipped(make_env):
    env = make_env("STT", suite=None)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 0.0, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    _, _, _, _, info = env.step(np.array([50.0, 0.0, -9.0], np.float32))
    assert info["action_clipped"] == 2
    cfg = env.unwrapped.cfg
    assert np.allclose(env.unwrapped.sim_state().robot.command, [cfg.max_vx, 0.0, -cfg.max_wz])


def test_bad_config_gets_clear_errors():
    with pytest.raises(ValueError, match="unknown split"):
        EvtTrackEnv(task="XT", image_size=96)
    with pytest.raises(ValueError, match="too small"):
        EvtTrackEnv(task="DT", image_size=16)
    with pytest.raises(ValueError, match="unknown suite"):
        EvtTrackEnv(task="DT", image_size=96, suite="nope")


def test_lerobot_preprocessing_gives_the_schema_keys():
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    import lerobot_refertrack  # noqa: F401  (registers the env config)

    cfg = make_env_config("evt_track", task="AT", image_size=96, num_slots=6)
    vec = make_env(cfg, n_envs=2)["evt_track"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        out = preprocess_observation(obs)
        assert out[schema.IMAGE_KEY].shape == (2, 3, 96, 96)
        assert out[schema.STATE_KEY].shape == (2, 3)
        assert out[schema.CATALOG_BOXES_KEY].shape == (2, 6, 4)
        assert out[schema.CATALOG_VALID_KEY].shape == (2, 6)
        assert out[schema.CATALOG_TRACK_ID_KEY].shape == (2, 6)
        assert set(env_to_policy_features(cfg)) == {
            schema.ACTION_KEY, schema.STATE_KEY, schema.IMAGE_KEY,
            schema.CATALOG_BOXES_KEY, schema.CATALOG_VALID_KEY, schema.CATALOG_TRACK_ID_KEY,
        }  # fmt: skip
        tasks = vec.call("task_description")
        assert len(tasks) == 2 and all(isinstance(t, str) and t for t in tasks)
        assert vec.call("_max_episode_steps")[0] == 300
        obs, reward, term, trunc, info = vec.step(np.zeros((2, 3), np.float32))
        assert reward.shape == (2,) and "following" in info and "collision" in info
    finally:
        vec.close()


def test_catalog_matches_the_ground_truth(make_env):
    env = make_env("DT", suite=None)
    seen_target = 0
    for seed in (2, 3):
        obs, _ = env.reset(seed=seed)
        for t in range(12):
            det = env.unwrapped.sim_state().detections
            valid = obs["catalog.valid"] > 0
            assert valid.sum() == min(len(det.ids), 20)
            assert set(obs["catalog.track_id"][valid].tolist()) == set(det.ids.tolist())
            ti = det.target_index
            if ti is not None:
                seen_target += 1
                row = int(np.flatnonzero(obs["catalog.track_id"] == det.ids[ti])[0])
                box = obs["catalog.boxes"][row]
                assert 0.0 <= box[0] < box[2] <= 1.0 and 0.0 <= box[1] < box[3] <= 1.0
                assert np.allclose(box * 96, det.boxes_px[ti], atol=1e-4)
            obs, *_ = env.step(np.array([0.0, 0.0, 0.4 if t % 4 else -0.4], np.float32))
    assert seen_target > 0


def test_at_first_frame_shows_only_the_target(make_env):
    env = make_env("AT", suite=None)
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        det = env.unwrapped.sim_state().detections
        assert det.is_target.all() and len(det.ids) <= 1


def test_detector_callable_is_used(make_env):
    calls = []

    def drop_all(boxes, ids, visible, rng):
        calls.append(len(ids))
        return boxes[:0], ids[:0]

    env = EvtTrackEnv(task="STT", image_size=96, detector=drop_all)
    try:
        obs, _ = env.reset(seed=0)
        assert calls and obs["catalog.valid"].sum() == 0
    finally:
        env.close()


def _run(env, policy, seed):
    obs, info = env.reset(seed=seed)
    for _ in range(400):
        obs, reward, term, trunc, info = env.step(policy(env.unwrapped.sim_state()))
        if term or trunc:
            return term, trunc, info, env.unwrapped.sim_state().step
    raise AssertionError("episode did not end within 400 steps")


def _toward_target(s):
    v = s.target.position - s.robot.position
    bearing = (np.arctan2(v[1], v[0]) - s.robot.yaw + np.pi) % (2 * np.pi) - np.pi
    return np.array([1.5 * max(0.0, np.cos(bearing)), 0.0, np.clip(3 * bearing, -1.5, 1.5)], np.float32)


def test_episode_ends_on_collision():
    env = EvtTrackEnv(task="STT", image_size=96)
    try:
        term, trunc, info, steps = _run(env, _toward_target, seed=0)
        assert term and not trunc and info["end_reason"] == "collision" and info["collision"]
        assert info["cr"] == 1.0 and info["sr"] == 0.0 and not info["is_success"] and steps < 60
    finally:
        env.close()


def test_episode_ends_when_lost():
    from lerobot_refertrack.sim.env import SimConfig
    from lerobot_refertrack.sim.metrics import MetricConfig

    env = EvtTrackEnv(task="STT", image_size=96, config=SimConfig(metrics=MetricConfig(lost_distance_m=1.5)))
    try:
        spin = lambda s: np.array([0.0, 0.0, 1.5], np.float32)  # noqa: E731  (the target leaves the view)
        term, _, info, steps = _run(env, spin, seed=4)
        assert term and info["end_reason"] == "lost" and steps >= 21 and info["sr"] == 0.0
        assert info["lost_counter"] == 21  # 21 steps in a row beyond the lost distance without following
        assert 0.0 <= info["tr"] < 0.5
    finally:
        env.close()


def test_episode_ends_after_route_and_wait():
    from lerobot_refertrack.sim.env import SimConfig
    from lerobot_refertrack.sim.episodes import EpisodeConfig

    cfg = SimConfig(episode=EpisodeConfig(route_length_m=(1.0, 1.2)))
    env = EvtTrackEnv(task="STT", image_size=96, config=cfg)
    try:
        stay = lambda s: np.zeros(3, np.float32)  # noqa: E731
        term, _, info, steps = _run(env, stay, seed=4)
        ep = env.unwrapped.episode
        assert term and info["end_reason"] == "route_end"
        assert env.unwrapped.humans[0].finished_steps == ep.wait_steps and 5 <= ep.wait_steps <= 15
        assert info["is_success"] == bool(info["sr"])
    finally:
        env.close()


def test_truncates_at_the_step_cap():
    env = EvtTrackEnv(task="STT", image_size=96, max_steps=12)
    try:
        term, trunc, info, steps = _run(env, lambda s: np.zeros(3, np.float32), seed=0)
        assert trunc and not term and steps == 12 and info["end_reason"] == "max_steps"
    finally:
        env.close()


def test_named_detectors_resolve():
    from lerobot_refertrack.sim.env import gt_detector, resolve_detector

    assert resolve_detector("gt") is gt_detector
    det = resolve_detector("sim")  # the data room's noisy detector + ByteTrack, built once
    assert callable(det) and hasattr(det, "reset")
    with pytest.raises(ValueError, match="unknown detector"):
        resolve_detector("yolo")
    env = EvtTrackEnv(task="DT", image_size=96, detector="sim")
    try:
        obs, _ = env.reset(seed=3)
        for _ in range(3):
            obs, *_ = env.step(np.zeros(3, np.float32))
        assert obs["catalog.boxes"].shape == (20, 4) and np.isfinite(obs["catalog.boxes"]).all()
    finally:
        env.close()


def test_detector_model_adopts_the_env_resolution(make_env):
    env = make_env("DT", image_size=96, detector="sim").unwrapped
    assert (env.detector.config.image_width, env.detector.config.image_height) == (96, 96)
    obs, _ = env.reset(seed=0)
    boxes = obs["catalog.boxes"][obs["catalog.valid"] > 0]
    assert ((boxes >= 0) & (boxes <= 1)).all()
