"""The gym env: check_env, determinism, the state API, bad input, LeRobot's preprocessing and vector envs."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_refertrack import schema
from lerobot_refertrack.sim.env import EvtTrackEnv


def test_check_env_passes(make_env):
    env = make_env("DT", suite=None)
    check_env(env.unwrapped, skip_render_check=False)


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
    assert np.allclose(env.unwrapped.sim_state().robot.command, [1.5, 0.0, -1.5])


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
