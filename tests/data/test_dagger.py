"""Who drives while the oracle labels: noise on the executed command, and refertrack-dagger with a tiny checkpoint."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data import dagger
from lerobot_refertrack.data.collect import CollectConfig, parse_args
from lerobot_refertrack.data.episode import EpisodeJob, EpisodeRunner, NoisyExpert

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


class StandStill:
    """Executes nothing: the robot stays put while the expert labels."""

    def __init__(self) -> None:
        self.expert_actions: list[np.ndarray] = []

    def reset(self, job):
        self.expert_actions = []

    def act(self, obs, instruction, expert_action, job, step):
        self.expert_actions.append(np.asarray(expert_action).copy())
        return np.zeros(3, dtype=np.float32)


def test_the_labels_stay_the_experts_whoever_drives():
    driver = StandStill()
    runner = EpisodeRunner(64, 4, max_episode_steps=15, driver=driver)
    try:
        record = runner.run(EpisodeJob(index=0, split="STT", env_seed=3, seed=0))
    finally:
        runner.close()
    actions = record.frames[schema.ACTION_KEY]
    np.testing.assert_array_equal(actions, np.stack(driver.expert_actions).astype(np.float32))
    assert np.abs(actions).max() > 0.05  # the expert wanted to move
    assert np.abs(record.frames[schema.STATE_KEY]).max() < 1e-6  # and the robot never did
    # a driver with no TVBI queue: the column holds the history a perfect referrer would have, the target's box
    np.testing.assert_array_equal(record.frames[schema.TVBI_BOX_KEY], record.frames[schema.TARGET_BOX_KEY])


def test_noisy_expert_is_seeded_and_validated():
    n = NoisyExpert((0.1, 0.0, 0.2))
    job = EpisodeJob(index=4, split="DT", env_seed=0, seed=1)
    a = n.act({}, "", np.ones(3, np.float32), job, 7)
    assert np.array_equal(a, n.act({}, "", np.ones(3, np.float32), job, 7)) and a[1] == 1.0 and a[0] != 1.0
    assert not np.array_equal(a, n.act({}, "", np.ones(3, np.float32), job, 8))
    with pytest.raises(ValueError, match="three finite std"):
        NoisyExpert((0.1, -1.0, 0.0))
    with pytest.raises(ValueError, match="action_noise"):
        CollectConfig(action_noise=(0.0, 0.0, -0.1))
    assert parse_args(["--action_noise", "0.1,0,0.2"]).action_noise == (0.1, 0.0, 0.2)
    with pytest.raises(SystemExit) as err:
        parse_args(["--action_noise", "0.1,0"])
    assert err.value.code == 2


def test_dagger_rounds_write_every_episode_and_aggregate(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ckpt = write_tiny_checkpoint(tmp_path / "ckpt", num_slots=4, image_size=64)
    common = ["--policy_path", str(ckpt), "--num_episodes", "2", "--chunk_episodes", "1", "--image_size", "64"]
    common += ["--num_slots", "4", "--max_episode_steps", "12", "--mix", "0:1:0"]
    r1 = tmp_path / "r1"
    dagger.main([*common, "--output", str(r1), "--seed_start", "500"])
    outcomes = json.loads((r1 / "meta" / "collect_episodes.json").read_text())
    assert [o["env_seed"] for o in outcomes] == [500, 501]  # failed episodes are kept too
    ds = LeRobotDataset("local/r1", root=r1)
    assert ds.num_episodes == 2 and ds.num_frames == sum(o["length"] for o in outcomes)
    cols = ds.hf_dataset.with_format("numpy")
    slots = np.asarray(cols[schema.TARGET_SLOT_KEY]).reshape(-1)
    assert ((slots >= 0) & (slots <= 4)).all()
    # the checkpoint's own queue: each frame's box is "not seen" (zeros) or one of that frame's catalog rows
    queued = np.asarray(cols[schema.TVBI_BOX_KEY])[:, None, :]  # (N, 1, 4)
    rows = np.asarray(cols[schema.CATALOG_BOXES_KEY]).reshape(len(slots), 4, 4)  # (N, K, 4)
    valid = np.asarray(cols[schema.CATALOG_VALID_KEY]) > 0  # (N, K)
    is_row = ((np.abs(rows - queued).max(-1) < 1e-6) & valid).any(-1)  # (N,)
    assert (is_row | (queued[:, 0] == 0).all(-1)).all()
    r2 = tmp_path / "r2"
    dagger.main([*common, "--output", str(r2), "--seed_start", "600", "--expert_mix", "0.5", "--aggregate", str(r1)])
    agg = LeRobotDataset("local/agg", root=tmp_path / "r2_agg")
    assert agg.num_episodes == 4
    with pytest.raises(FileExistsError, match="--overwrite"):  # a finished round is not redone by accident
        dagger.main([*common, "--output", str(r1), "--seed_start", "500"])
    with pytest.raises(SystemExit) as err:
        dagger.main(["--policy_path", str(tmp_path / "none"), "--output", str(tmp_path / "x")])
    assert err.value.code == 2


def test_the_driver_takes_evaluation_switches_and_refuses_ground_truth(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "ckpt", num_slots=4, image_size=64)
    driver = dagger.PolicyDriver(f"{ckpt}@fallback_stop=false@refer_none_bias=-2")
    cfg = driver.runner.policy.config
    assert cfg.fallback_stop is False and cfg.refer_none_bias == -2.0
    assert dagger.PolicyDriver(str(ckpt)).runner.policy.config.refer_none_bias == 0.0  # no switch, the saved value
    for spec in (f"{ckpt}@gtbox", f"{ckpt}@refer_from=ground_truth"):
        with pytest.raises(ValueError, match="ground-truth switches"):
            dagger.driver_switches(spec)
    with pytest.raises(ValueError, match="unknown switch 'no_such'"):
        dagger.driver_switches(f"{ckpt}@no_such=1")
    with pytest.raises(ValueError, match="refer_hold"):  # a bad value is named by the config's own check
        dagger.PolicyDriver(f"{ckpt}@refer_hold=sideways")
    with pytest.raises(SystemExit) as err:
        dagger.main(["--policy_path", f"{ckpt}@gtbox", "--output", str(tmp_path / "x")])
    assert err.value.code == 2


def test_off_centre_starts_reach_the_env_and_are_validated():
    from lerobot_refertrack.data.collect import make_runner

    config = parse_args(["--start_yaw_offset_deg", "15,35", "--image_size", "64", "--num_slots", "4"])
    assert config.start_yaw_offset_deg == (15.0, 35.0)
    env, _ = make_runner(config)._env("STT")
    assert env.unwrapped.cfg.episode.start_yaw_offset_deg == (15.0, 35.0)
    assert env.unwrapped.cfg.metrics.max_steps == 300  # the cap as the env's own
    env.close()
    for bad in ("15", "35,15", "0,95"):
        with pytest.raises(SystemExit) as err:
            parse_args(["--start_yaw_offset_deg", bad])
        assert err.value.code == 2


def test_close_starts_reach_the_env_and_put_the_robot_that_close():
    from lerobot_refertrack.data.collect import make_runner

    config = parse_args(["--start_distance_m", "0.7,0.9", "--image_size", "64", "--num_slots", "4"])
    assert config.start_distance_m == (0.7, 0.9)
    env, _ = make_runner(config)._env("STT")
    assert env.unwrapped.cfg.episode.start_distance_m == (0.7, 0.9)
    env.reset(seed=3)
    state = env.unwrapped.sim_state()
    d = float(np.hypot(*(state.target.position - state.robot.position)))
    assert 0.7 - 1e-6 <= d <= 0.9 + 1e-6, d  # the val suites' range is 1.6-2.6 m
    env.close()
    assert make_runner(parse_args([]))._env("STT")[0].unwrapped.cfg.episode.start_distance_m == (1.6, 2.6)
    for bad in ("0.9", "1.0,0.8", "0.3,0.9"):  # 0.3 m is inside the 0.5 m collision distance
        with pytest.raises(SystemExit) as err:
            parse_args(["--start_distance_m", bad])
        assert err.value.code == 2


def test_the_labelling_expert_takes_oracle_overrides(tmp_path):
    from lerobot_refertrack.data.collect import make_runner

    args = ["--image_size", "64", "--num_slots", "4", "--oracle_set", "feedforward=0", "end_range=-1"]
    config = parse_args(args)
    assert config.oracle.feedforward == 0.0 and config.oracle.end_range == -1.0
    assert config.oracle.safety_s == CollectConfig().oracle.safety_s  # the fields not named stay the defaults
    assert make_runner(config).oracle_config == config.oracle
    (tmp_path / "config.json").write_text("{}")  # refertrack-dagger reads the same flag
    dagger_config, _ = dagger.parse_args(["--policy_path", str(tmp_path), "--output", str(tmp_path / "r"), *args])
    assert dagger_config.oracle == config.oracle
    for bad in ("nope=1", "feedforward", "end_holonomic=yes"):
        with pytest.raises(SystemExit) as err:
            parse_args(["--oracle_set", bad])
        assert err.value.code == 2
