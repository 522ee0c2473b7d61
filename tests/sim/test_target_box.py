"""``expose_target_box``: the env's optional ``target.box`` (the target's catalog row) and its LeRobot mapping."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_refertrack import schema
from lerobot_refertrack.perception.sim_detector import SimDetector
from lerobot_refertrack.sim.config import EvtTrackEnvConfig
from lerobot_refertrack.sim.env import EvtTrackEnv

S, K = 64, 4


class DropOne:
    """The ground-truth detector without the person ``drop`` (set after reset): the target missed on purpose."""

    def __init__(self) -> None:
        self.drop = -1
        self.last_sources = np.zeros(0, dtype=np.int64)

    def __call__(self, boxes, ids, visible_px, rng):
        keep = np.asarray(ids) != self.drop
        self.last_sources = np.asarray(ids, dtype=np.int64)[keep]
        return np.asarray(boxes)[keep], np.asarray(ids)[keep]


def _steps(env, n: int):
    obs, _ = env.reset(seed=3)
    yield obs
    for _ in range(n):
        obs, _, term, trunc, _ = env.step(np.array([0.3, 0.0, 0.2], np.float32))
        if term or trunc:
            return
        yield obs


def test_off_by_default_observation_and_features_unchanged():
    env = EvtTrackEnv("DT", image_size=S, num_slots=K, suite="val", render_mode=None)
    try:
        obs, _ = env.reset(seed=0)
        assert "target.box" not in obs and "target.box" not in env.observation_space.spaces
    finally:
        env.close()
    cfg = EvtTrackEnvConfig(task="DT", image_size=S, num_slots=K)
    assert "target.box" not in cfg.features and "target.box" not in cfg.features_map
    assert cfg.gym_kwargs["expose_target_box"] is False


def test_gt_detector_box_is_the_target_row_and_the_catalog_is_unchanged():
    on = EvtTrackEnv("DT", image_size=S, num_slots=K, detector="gt", suite="val", expose_target_box=True)
    off = EvtTrackEnv("DT", image_size=S, num_slots=K, detector="gt", suite="val")
    try:
        check_env(on, skip_render_check=True)
        seen = 0
        for a, b in zip(_steps(on, 12), _steps(off, 12)):
            for key in ("catalog.boxes", "catalog.valid", "catalog.track_id"):
                assert np.array_equal(a[key], b[key])  # the option adds a key and changes nothing else
            assert on.observation_space["target.box"].contains(a["target.box"])
            rows = np.flatnonzero((a["catalog.track_id"] == on.humans[0].id) & (a["catalog.valid"] > 0))
            if rows.size:  # the gt detector's track id is the person id
                assert np.array_equal(a["target.box"], a["catalog.boxes"][rows[0]])
                seen += 1
            else:
                assert not a["target.box"].any()
        assert seen > 0
    finally:
        on.close()
        off.close()


def test_sim_detector_box_matches_the_detection_of_the_target():
    det = SimDetector()
    env = EvtTrackEnv("DT", image_size=S, num_slots=K, detector=det, suite="val", expose_target_box=True)
    try:
        seen = 0
        for obs in _steps(env, 12):
            hit = np.flatnonzero(det.last_sources == env.humans[0].id)
            if not hit.size:
                assert not obs["target.box"].any()
                continue
            expected = np.clip(det.last_boxes[hit[0]] / S, 0.0, 1.0).astype(np.float32)
            in_catalog = (np.abs(obs["catalog.boxes"] - expected).max(-1) < 1e-6) & (obs["catalog.valid"] > 0)
            if in_catalog.any():
                np.testing.assert_allclose(obs["target.box"], expected, atol=1e-6)
                seen += 1
            else:  # detected but cut from the top K
                assert not obs["target.box"].any()
        assert seen > 0
    finally:
        env.close()


def test_zeros_when_the_detector_misses_the_target():
    det = DropOne()
    env = EvtTrackEnv("DT", image_size=S, num_slots=K, detector=det, suite="val", expose_target_box=True)
    try:
        env.reset(seed=3)
        det.drop = env.humans[0].id
        obs, *_ = env.step(np.zeros(3, np.float32))
        assert not obs["target.box"].any() and obs["target.box"].shape == (4,)
        det.drop = -1
        obs, *_ = env.step(np.zeros(3, np.float32))
        if (obs["catalog.track_id"] == env.humans[0].id).any():
            assert obs["target.box"].any()
    finally:
        env.close()


def test_a_detector_without_sources_is_refused():
    with pytest.raises(ValueError, match="expose_target_box needs a detector that reports the ground-truth person"):
        EvtTrackEnv("DT", image_size=S, num_slots=K, detector=lambda b, i, v, r: (b, i), expose_target_box=True)


def test_lerobot_maps_it_to_the_target_box_key():
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    cfg = EvtTrackEnvConfig(task="DT", image_size=S, num_slots=K, expose_target_box=True, episode_length=5)
    assert cfg.features_map["target.box"] == schema.TARGET_BOX_KEY
    assert tuple(env_to_policy_features(cfg)[schema.TARGET_BOX_KEY].shape) == (4,)
    vec = cfg.create_envs(2)["evt_track"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
    finally:
        vec.close()
    assert tuple(batch[schema.TARGET_BOX_KEY].shape) == (2, 4)
    np.testing.assert_array_equal(batch[schema.TARGET_BOX_KEY].numpy(), obs["target.box"])
