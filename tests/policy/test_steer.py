"""Free-space steering (avoid.py): a forward command whose drive runs into what the scan shows turns onto the nearest
passable column's bearing; a free way, backing up, creeping or a turn beyond the outer columns pass unchanged; nothing
passable stops the drive and turns towards the freer side. It runs in the policy (steer_free_space) on the head's
prediction or the env's true scan (expose_free_space)."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from refertrack_testlib import ConstantFollower, episode, stream_obs, tiny_config

import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
from lerobot_refertrack import schema
from lerobot_refertrack.avoid import HeldSteering, SteerConfig, passable, steer
from lerobot_refertrack.baselines import BASELINES, WithSteering
from lerobot_refertrack.bench.eval import parse_method_spec
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.sim.config import EvtTrackEnvConfig
from lerobot_refertrack.sim.free_space import FreeSpaceConfig, free_space

BEARINGS = FreeSpaceConfig().bearings()  # (16,) left (positive) to right
F = BEARINGS.shape[0]
CFG = SteerConfig()
CHECKPOINT = Path(__file__).parents[2] / "checkpoints" / "refertrack_tiny_v5"


def _scan(near: dict[int, float]) -> np.ndarray:
    """(1, F) a free scan (the 4 m range) with the given columns ending at the given metres."""
    scan = np.full((1, F), 4.0)
    for col, metres in near.items():
        scan[0, col] = metres
    return scan


def test_a_free_way_and_a_side_obstacle_outside_the_corridor_pass_unchanged():
    cmd = np.array([[1.0, 0.0, 0.2]])
    out, steered = steer(cmd, _scan({}), BEARINGS, CFG)
    np.testing.assert_array_equal(out, cmd)
    assert not steered.any()
    # the rightmost column (about -43 degrees) ends at 1 m: 0.68 m to the side of the straight ray, outside 0.35 m
    out, steered = steer(np.array([[1.0, 0.0, 0.0]]), _scan({F - 1: 1.0}), BEARINGS, CFG)
    assert not steered.any() and out[0, 2] == 0.0


def test_a_wall_ahead_turns_the_drive_onto_the_nearest_free_bearing():
    # the middle four columns (about +-11 degrees) end at 1.2 m; the rest is free
    wall = _scan({c: 1.2 for c in range(6, 10)})
    cmd = np.array([[1.0, 0.0, 0.1]])  # straight on, a little left
    out, steered = steer(cmd, wall, BEARINGS, CFG)
    assert steered.all()
    assert out[0, 0] == 1.0  # the forward speed kept
    chosen = out[0, 2] * CFG.horizon_s / 2  # the chord bearing the new yaw rate points at
    ok = passable(wall, BEARINGS, BEARINGS[None], np.array([1.0]), CFG)[0]
    assert ok[np.argmin(np.abs(BEARINGS - chosen))]  # it is a passable column ...
    assert chosen > 0  # ... on the left, the side the command leaned to
    left_free = BEARINGS[ok & (BEARINGS > 0)]
    assert np.isclose(chosen, left_free.min())  # and the nearest such one
    mirrored, _ = steer(np.array([[1.0, 0.0, -0.1]]), wall, BEARINGS, CFG)
    assert mirrored[0, 2] == pytest.approx(-out[0, 2])  # the symmetric wall, the symmetric answer


def test_nothing_passable_stops_the_drive_and_turns_to_the_freer_side():
    blocked = np.full((1, F), 0.4)
    blocked[0, :4] = 1.0  # a little more floor on the left
    out, steered = steer(np.array([[0.8, 0.0, -0.3]]), blocked, BEARINGS, CFG)
    assert steered.all()
    np.testing.assert_allclose(out[0], [0.0, 0.0, CFG.blocked_turn_rate])


def test_backing_up_creeping_and_turns_beyond_the_columns_are_not_steered():
    wall = np.full((1, F), 0.3)
    for cmd in ([-0.5, 0.0, 0.2], [0.04, 0.0, 0.0], [1.0, 0.0, 2.0]):  # back, creep, chord 1 rad > the 43 deg column
        out, steered = steer(np.array([cmd]), wall, BEARINGS, CFG)
        np.testing.assert_array_equal(out[0], cmd)
        assert not steered.any()


def test_envs_are_steered_independently():
    scans = np.concatenate([_scan({c: 1.2 for c in range(6, 10)}), _scan({})])  # (2, F)
    cmd = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out, steered = steer(cmd, scans, BEARINGS, CFG)
    assert steered.tolist() == [True, False]
    np.testing.assert_array_equal(out[1], cmd[1])


def test_a_held_turn_in_place_keeps_its_side_until_a_forward_command_is_sent():
    left_freer = np.full((1, F), 0.4)
    left_freer[0, :4] = 1.0  # nothing passable, a little more floor on the left
    right_freer = left_freer[:, ::-1].copy()  # as the robot turns, the freer side flips
    ahead, rate = np.array([[0.8, 0.0, 0.0]]), CFG.blocked_turn_rate
    plain = HeldSteering(CFG, batch_size=1)  # hold_turn off: the stateless steer, which flips with the scan
    assert plain(ahead, left_freer, BEARINGS)[0][0, 2] == rate
    assert plain(ahead, right_freer, BEARINGS)[0][0, 2] == -rate
    held = HeldSteering(SteerConfig(hold_turn=True), batch_size=1)
    assert held(ahead, left_freer, BEARINGS)[0][0, 2] == rate
    out, steered = held(ahead, right_freer, BEARINGS)
    assert steered.all() and out[0].tolist() == [0.0, 0.0, rate]  # the side it began on
    back = np.array([[-0.3, 0.0, 0.2]])
    np.testing.assert_array_equal(held(back, right_freer, BEARINGS)[0], back)  # backing up is sent as it is ...
    assert held(ahead, right_freer, BEARINGS)[0][0, 2] == rate  # ... and does not end the turn
    out, steered = held(ahead, _scan({}), BEARINGS)  # a free way: the forward command goes out, the turn is over
    assert not steered.any() and out[0, 0] == 0.8
    assert held(ahead, right_freer, BEARINGS)[0][0, 2] == -rate  # a new turn takes the freer side again
    held.reset()
    assert held.side.tolist() == [0.0]


def test_held_turns_are_per_env():
    scans = np.concatenate([np.full((1, F), 0.4), _scan({})])  # env 0 blocked, env 1 free
    scans[0, :4] = 1.0
    held = HeldSteering(SteerConfig(hold_turn=True), batch_size=2)
    held(np.array([[0.8, 0.0, 0.0], [0.8, 0.0, 0.0]]), scans, BEARINGS)
    assert held.side.tolist() == [1.0, 0.0]


@pytest.mark.parametrize(
    ("cmd", "scan", "match"),
    [
        (np.zeros((2, 3)), np.zeros((1, F)), "expects \\(B, 3\\) commands"),
        (np.zeros((1, 3)), np.zeros((1, F - 1)), "expects \\(B, 3\\) commands"),
        (np.zeros((1, 3)), np.full((1, F), np.nan), "free space must be finite"),
    ],
)
def test_bad_input_is_refused(cmd, scan, match):
    with pytest.raises(ValueError, match=match):
        steer(cmd, scan, BEARINGS, CFG)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="clearance_m must be a finite number > 0"):
        SteerConfig(clearance_m=0.0)
    with pytest.raises(ValueError, match="steer_<name>.*horizon_s"):
        tiny_config(steer_free_space="ground_truth", steer_horizon_s=float("nan"))
    with pytest.raises(ValueError, match="steer_free_space must be one of"):
        tiny_config(steer_free_space="lidar")
    with pytest.raises(ValueError, match="'predicted' needs aux_free_space_loss_weight > 0"):
        tiny_config(steer_free_space="predicted")
    assert tiny_config().steering() is None  # off by default: the paper's policy alone
    assert tiny_config(steer_free_space="ground_truth").needs_free_space


def _pair(**switches) -> tuple[RefertrackPolicy, RefertrackPolicy]:
    """A policy with the switches and the same weights without steering."""
    torch.manual_seed(0)
    base = dict(num_slots=4, history_len=4, num_waypoints=4, fallback_stop=False)
    policy = RefertrackPolicy(tiny_config(**base, **switches)).eval()
    plain_switches = {k: v for k, v in switches.items() if not k.startswith("steer_")}
    plain = RefertrackPolicy(tiny_config(**base, **plain_switches)).eval()
    plain.load_state_dict(policy.state_dict())
    return policy, plain


def test_the_policy_steers_on_the_true_scan_and_a_free_scan_changes_nothing():
    policy, plain = _pair(steer_free_space="ground_truth")
    ep = episode(0, 3, 2, 4, n_valid=3)
    wall = torch.full((2, F), 0.3)  # nothing passable: a forward command stops
    free = torch.full((2, F), 4.0)
    with torch.no_grad():
        ref = [plain.select_action(stream_obs(ep, t)) for t in range(3)]
        out, steered = [], []
        for t in range(3):
            out.append(policy.select_action(stream_obs(ep, t, {schema.FREE_SPACE_KEY: wall if t == 1 else free})))
            steered.append(policy.last_output["steered"])
    torch.testing.assert_close(out[0], ref[0])  # a free way: the policy's own command
    expected, which = steer(ref[1].numpy(), wall.numpy(), BEARINGS, CFG)
    assert which.any() and torch.equal(steered[1], torch.as_tensor(which))
    torch.testing.assert_close(out[1], torch.as_tensor(expected, dtype=torch.float32))
    assert not steered[2].any()
    torch.testing.assert_close(out[2], ref[2])  # the memory is not steered: only the sent command is
    with pytest.raises(ValueError, match="needs 'observation.free_space'.*expose_free_space"):
        policy.select_action(stream_obs(ep, 0))
    with pytest.raises(ValueError, match="free_space_columns=16"):
        policy.select_action(stream_obs(ep, 0, {schema.FREE_SPACE_KEY: torch.full((2, F - 1), 4.0)}))
    folded = torch.full((4, F // 2), 4.0)  # 32 values, not (2, 16): never reshaped into it
    with pytest.raises(ValueError, match="must be \\(B=2, free_space_columns=16\\)"):
        policy.select_action(stream_obs(ep, 0, {schema.FREE_SPACE_KEY: folded}))


def test_the_policy_steers_on_its_own_head():
    policy, _ = _pair(aux_free_space_loss_weight=1.0, steer_free_space="predicted")
    ep = episode(0, 1, 2, 4, n_valid=3)
    with torch.no_grad():
        cmd = policy.select_action(stream_obs(ep, 0))  # no scan in the batch: the head's prediction is read
    scan = policy.last_output["free_space_m"].numpy()
    assert scan.shape == (2, F) and "steered" in policy.last_output
    assert torch.isfinite(cmd).all()


def test_eval_and_lerobot_eval_spell_it():
    spec = f"{CHECKPOINT}@steer_free_space=ground_truth@steer_clearance_m=0.3"
    name, _, _, switches = parse_method_spec(spec)
    assert switches == {"steer_free_space": "ground_truth", "steer_clearance_m": 0.3}
    assert name == "refertrack_tiny_v5_steer_free_spaceground_truth_steer_clearance_m0.3"
    spec = f"{CHECKPOINT}@steer_hold_turn=true@fallback_max_speed=1.5@refer_centre_mode=replace"
    assert parse_method_spec(spec)[3] == {
        "steer_hold_turn": True,
        "fallback_max_speed": 1.5,
        "refer_centre_mode": "replace",
    }
    env_cfg = EvtTrackEnvConfig(task="STT", expose_free_space=True)  # lerobot-eval --env.expose_free_space=true
    assert env_cfg.features_map["free_space"] == schema.FREE_SPACE_KEY
    assert env_cfg.features["free_space"].shape == (F,) and env_cfg.gym_kwargs["expose_free_space"]
    assert "free_space" not in EvtTrackEnvConfig(task="STT").features


def test_the_env_exposes_the_label_as_the_scan():
    env = gym.make("gym_evt_track/STT", image_size=64, detector="sim", suite="val", expose_free_space=True)
    try:
        obs, _ = env.reset(seed=0)
        label = free_space(env.unwrapped.sim_state(), env.unwrapped.free_space_config)
        np.testing.assert_array_equal(obs["free_space"], label)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.array([0.5, 0.0, 0.3], dtype=np.float32))
        np.testing.assert_array_equal(obs["free_space"], free_space(env.unwrapped.sim_state()))
    finally:
        env.close()
    plain = gym.make("gym_evt_track/STT", image_size=64, detector="sim", suite="val")
    try:
        assert "free_space" not in plain.reset(seed=0)[0]  # off by default: the observation as it was
    finally:
        plain.close()


def test_a_baseline_with_steering_steers_on_the_true_scan():
    env = gym.make("gym_evt_track/STT", image_size=64, detector="sim", suite="val")
    try:
        obs, _ = env.reset(seed=0)
        ctrl = WithSteering(ConstantFollower([1.0, 0.0, 0.0]))
        ctrl.reset(obs, env)
        changed = 0
        for _ in range(40):  # drive straight on: the steering must meet the scene's walls
            sent, slot = ctrl.act(obs, env)
            scan = free_space(env.unwrapped.sim_state())[None]
            expected, which = steer(np.array([[1.0, 0.0, 0.0]]), scan, BEARINGS, CFG)
            np.testing.assert_allclose(sent, expected[0], rtol=1e-6)
            changed += int(which[0])
            obs, *_ = env.step(sent)
        assert changed > 0 and slot == 0
    finally:
        env.close()
    assert "ibvs_steer" in BASELINES
    assert BASELINES["ibvs_floor_hold"]().steering.config.hold_turn
    assert not BASELINES["ibvs_floor"]().steering.config.hold_turn


def test_the_policy_holds_its_turn_with_steer_hold_turn():
    policy, _ = _pair(steer_free_space="ground_truth", steer_hold_turn=True)
    ep = episode(0, 3, 2, 4, n_valid=3)
    left_freer = torch.full((2, F), 0.4)
    left_freer[:, :4] = 1.0
    with torch.no_grad():
        policy.select_action(stream_obs(ep, 0, {schema.FREE_SPACE_KEY: left_freer}))
        assert policy.steering.config.hold_turn
        side = policy.steering.side.copy()  # +1 where a forward command was blocked, else 0
        out = policy.select_action(stream_obs(ep, 1, {schema.FREE_SPACE_KEY: left_freer.flip(-1)}))
    stuck = policy.last_output["steered"].numpy() & (side != 0) & (out[:, 0].numpy() == 0)
    assert stuck.any() and np.allclose(out[stuck, 2].numpy(), CFG.blocked_turn_rate * side[stuck])  # not flipped
    policy.reset()
    assert policy.steering is None
