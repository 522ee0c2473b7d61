"""The floor scan (perception/floor.py): where the floor's colour ends in each image column, projected on the floor
plane, with the floor's colour voted per episode; the policy's steering reads it with steer_free_space='floor'."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from refertrack_testlib import ConstantFollower, episode, stream_obs, tiny_config

import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
from lerobot_refertrack.avoid import SteerConfig, steer
from lerobot_refertrack.baselines import BASELINES, WithSteering
from lerobot_refertrack.perception.floor import FloorScan, FloorScanConfig
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.sim.env import EvtTrackEnv
from lerobot_refertrack.sim.free_space import FreeSpaceConfig

H = W = 64
FLOOR = np.array([0.55, 0.6, 0.4], dtype=np.float32)
WALL = np.array([0.85, 0.85, 0.85], dtype=np.float32)
CFG = FloorScanConfig()


def _room(top_rows: list[int]) -> np.ndarray:
    """(3, H, W) a wall down to ``top_rows[c]`` (the first floor row of strip c, counted from the image top), floor
    below it."""
    image = np.empty((H, W, 3), dtype=np.float32)
    image[:] = WALL
    strip = W // CFG.columns
    for c, top in enumerate(top_rows):
        image[top:, c * strip : (c + 1) * strip] = FLOOR
    return image.transpose(2, 0, 1)


def _expected(top: int, column: int, share: float = 1.0) -> float:
    """``share`` of the floor plane distance of row ``top``'s centre along strip ``column``'s bearing (level 90-degree
    camera)."""
    forward = CFG.camera_height_m * (H / 2) / (top + 0.5 - H / 2)
    return min(share * forward / math.cos(CFG.bearings()[column]), CFG.max_range_m)


def _scan(images: np.ndarray, boxes: np.ndarray | None = None, scanner: FloorScan | None = None) -> np.ndarray:
    scanner = scanner or FloorScan(CFG, batch_size=images.shape[0])
    boxes = np.zeros((images.shape[0], 1, 4), np.float32) if boxes is None else boxes
    return scanner(images, boxes, (boxes.sum(-1) > 0).astype(np.float32))


def test_the_floor_edge_row_gives_the_floor_plane_distance_per_column():
    tops = [40 + (c % 4) * 4 for c in range(CFG.columns)]  # rows 40..52: 1.8 m to 4.8 m forward
    scan = _scan(_room(tops)[None])[0]
    expected = [_expected(t, c) for c, t in enumerate(tops)]
    np.testing.assert_allclose(scan, expected, rtol=1e-5)
    assert scan.max() == CFG.max_range_m and scan.min() < 2.5  # near walls and the clipped far ones both read


def test_a_pitched_camera_moves_the_horizon_and_the_distances():
    pitched = FloorScanConfig(camera_pitch_deg=10.0)
    fy = (H / 2) / math.tan(math.radians(pitched.vfov_deg) / 2)
    assert np.isinf(pitched.row_distances(H)).sum() == math.ceil(H / 2 - fy * math.tan(math.radians(10.0)) - 0.5)
    scan = FloorScan(pitched)(_room([40] * CFG.columns)[None], np.zeros((1, 1, 4)), np.zeros((1, 1)))[0]
    forward = pitched.camera_height_m / math.tan(math.radians(10.0) + math.atan((40 + 0.5 - H / 2) / fy))
    np.testing.assert_allclose(scan, np.minimum(forward / np.cos(pitched.bearings()), 4.0), rtol=1e-5)


def test_no_floor_in_the_bottom_row_reads_the_nearest_visible_distance_and_a_wall_votes_nothing():
    tops = [44] * CFG.columns
    image = _room(tops)
    image[:, -3:, :8] = 0.1  # an obstacle filling the bottom rows of the first two strips
    scan = _scan(image[None])[0]
    expected = [_expected(H - 1, c, CFG.near_fraction) if c < 2 else _expected(44, c) for c in range(16)]
    np.testing.assert_allclose(scan, expected, rtol=1e-5)
    wall_only = np.broadcast_to(WALL[:, None, None], (3, H, W)).copy()
    scanner = FloorScan(CFG)
    near = [_expected(H - 1, c, CFG.near_fraction) for c in range(16)]  # below the nearest floor the camera sees
    np.testing.assert_allclose(_scan(wall_only[None], scanner=scanner)[0], near, rtol=1e-5)  # wall above the horizon
    assert scanner.floor_colour(0) is None


def test_people_are_not_obstacles():
    tops = [44] * CFG.columns
    image = _room(tops)
    image[:, 46:60, 28:36] = np.array([0.8, 0.1, 0.1])[:, None, None]  # a person on the floor, strips 7 and 8
    box = np.array([[[28 / W, 46 / H, 36 / W, 60 / H]]], np.float32)  # rows inside a box are read through
    with_box = _scan(image[None], box)[0]
    without = _scan(image[None])[0]
    np.testing.assert_allclose(with_box[7:9], [_expected(44, 7), _expected(44, 8)], rtol=1e-5)  # seen through
    assert (without[7:9] < with_box[7:9]).all()  # without its box the person ends the floor at its feet


def test_a_box_margin_reads_through_a_person_wider_than_its_box():
    """A person whose feet stick out of its (jittered) box ends the floor there; widening the box reads through it."""
    tops = [44] * CFG.columns
    image = _room(tops)
    image[:, 46:60, 28:36] = np.array([0.8, 0.1, 0.1])[:, None, None]  # the person, strips 7 and 8
    box = np.array([[[29 / W, 47 / H, 35 / W, 57 / H]]], np.float32)  # 1 px short each side, 3 rows short below
    tight = _scan(image[None], box)[0]
    wide = FloorScan(FloorScanConfig(box_margin=0.25), batch_size=1)  # rows 44.5-59.5, columns 27.5-36.5
    widened = _scan(image[None], box, wide)[0]
    assert (tight[7:9] < widened[7:9]).all()  # the tight box leaves the feet as an obstacle
    np.testing.assert_allclose(widened[7:9], [_expected(44, 7), _expected(44, 8)], rtol=1e-5)
    np.testing.assert_allclose(widened[:7], tight[:7])  # strips away from the person are unchanged


def test_the_floor_colour_is_voted_over_the_episode_and_reset_forgets_it():
    scanner = FloorScan(CFG)
    tops = [44] * CFG.columns
    for _ in range(3):
        _scan(_room(tops)[None], scanner=scanner)
    np.testing.assert_allclose(scanner.floor_colour(0), FLOOR, atol=1e-6)
    crate = _room(tops)
    crate[:, 48:, 16:48] = np.array([0.3, 0.2, 0.6])[:, None, None]  # a low crate fills the bottom centre
    scan = _scan(crate[None], scanner=scanner)[0]
    np.testing.assert_allclose(scanner.floor_colour(0), FLOOR, atol=1e-6)  # still the floor's colour
    assert (scan[4:12] < 1.5).all() and (scan[:4] > 2.0).all()  # the crate ends the floor, the sides do not
    scanner.reset()
    assert scanner.floor_colour(0) is None


def test_on_the_simulator_it_tracks_the_true_scan():
    env = EvtTrackEnv(task="STT", image_size=128, num_slots=8, detector="gt", suite="val", expose_free_space=True)
    scanner, errors, spreads = FloorScan(CFG), [], []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        scanner.reset()
        for _ in range(10):
            image = np.asarray(obs["pixels"]["front"], np.float32).transpose(2, 0, 1)[None] / 255.0
            scan = scanner(image, obs["catalog.boxes"][None], obs["catalog.valid"][None])[0]
            errors.append(np.abs(scan - obs["free_space"]).mean())
            spreads.append(np.abs(obs["free_space"] - obs["free_space"].mean()).mean())
            obs, *_ = env.step(np.array([0.5, 0.0, 0.3], np.float32))
    env.close()
    assert np.mean(errors) < 0.5 * np.mean(spreads)  # well under a constant scan's error


@pytest.mark.parametrize(
    ("images", "boxes", "match"),
    [
        (np.zeros((1, 4, H, W)), np.zeros((1, 1, 4)), r"\(B=1, 3, H, W\)"),
        (np.full((1, 3, H, W), np.nan), np.zeros((1, 1, 4)), "must be finite"),
        (np.zeros((1, 3, H, W)), np.zeros((1, 1, 3)), r"\(B=1, K, 4\) boxes"),
        (np.full((1, 3, H, W), 255.0), np.zeros((1, 1, 4)), r"in \[0, 1\] \(divide uint8 frames by 255\)"),
    ],
)
def test_bad_input_is_refused(images, boxes, match):
    with pytest.raises(ValueError, match=match):
        FloorScan(CFG)(images, boxes, np.zeros(boxes.shape[:2]))


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="color_tol"):
        FloorScanConfig(color_tol=0.0)
    with pytest.raises(ValueError, match="floor_camera_height_m"):
        tiny_config(steer_free_space="floor", floor_camera_height_m=-1.0)
    with pytest.raises(ValueError, match="box_margin"):
        tiny_config(steer_free_space="floor", floor_box_margin=float("nan"))
    assert FloorScanConfig().bearings() == pytest.approx(FreeSpaceConfig().bearings())  # the label's columns


def test_the_policy_steers_on_the_floor_scan():
    torch.manual_seed(0)
    base = dict(num_slots=4, history_len=4, num_waypoints=4, fallback_stop=False)
    policy = RefertrackPolicy(tiny_config(**base, steer_free_space="floor")).eval()
    plain = RefertrackPolicy(tiny_config(**base)).eval()
    plain.load_state_dict(policy.state_dict())
    ep = episode(0, 2, 2, 4, n_valid=3)
    frames = torch.as_tensor(np.stack([_room([34] * CFG.columns), _room([44] * CFG.columns)]))  # (2, 3, H, W)
    ep["images"] = torch.nn.functional.interpolate(frames, size=ep["images"].shape[-2:])[None].repeat(2, 1, 1, 1, 1)
    ep["boxes"], ep["valid"] = torch.zeros_like(ep["boxes"]), torch.zeros_like(ep["valid"])
    scanner = FloorScan(tiny_config(**base).floor_scan(), batch_size=2)
    with torch.no_grad():
        for t in range(2):
            ref = plain.select_action(stream_obs(ep, t))
            out = policy.select_action(stream_obs(ep, t))
            scan = scanner(ep["images"][t].numpy(), ep["boxes"][t].numpy(), ep["valid"][t].numpy())
            np.testing.assert_allclose(policy.last_output["floor_scan_m"].numpy(), scan)
            expected, which = steer(ref.numpy(), scan, CFG.bearings(), policy.config.steering())
            torch.testing.assert_close(out, torch.as_tensor(expected, dtype=torch.float32))
            assert torch.equal(policy.last_output["steered"], torch.as_tensor(which))
    policy.reset()
    assert policy.floor is None  # the next episode votes afresh


def test_a_baseline_with_floor_steering_steers_on_the_camera_frame():
    env = gym.make("gym_evt_track/STT", image_size=64, detector="sim", suite="val")
    try:
        obs, _ = env.reset(seed=0)
        ctrl = WithSteering(ConstantFollower([1.0, 0.0, 0.0]), floor=CFG)
        ctrl.reset(obs, env)
        scanner, changed = FloorScan(CFG), 0
        for _ in range(40):  # drive straight on: the steering must meet the scene's walls
            sent, _ = ctrl.act(obs, env)
            frame = np.asarray(obs["pixels"]["front"], np.float32).transpose(2, 0, 1)[None] / 255.0
            scan = scanner(frame, obs["catalog.boxes"][None], obs["catalog.valid"][None])
            expected, which = steer(np.array([[1.0, 0.0, 0.0]]), scan, CFG.bearings(), SteerConfig())
            np.testing.assert_allclose(sent, expected[0], rtol=1e-6)
            changed += int(which[0])
            obs, *_ = env.step(sent)
        assert changed > 0
    finally:
        env.close()
    assert "ibvs_floor" in BASELINES
