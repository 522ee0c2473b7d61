"""Stall recovery (stall.py): a forward command that the base does not follow for detect_steps steps starts a straight
back-out of backout_steps commands, the follower's yaw rate kept; a moving base, or one told to stand, never backs out.
It runs in the policy (stall_backout_steps > 0) and around a baseline (ibvs_stall)."""

import numpy as np
import pytest
import torch
from refertrack_testlib import ConstantFollower, episode, stream_obs, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.baselines import BASELINES, WithStallRecovery
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.stall import StallRecovery, StallRecoveryConfig

FORWARD = np.array([[0.8, 0.0, 0.3]])  # (1, 3) a forward command with a turn
STILL = np.zeros((1, 3))  # the measured velocity of a base held by a wall


def test_a_held_base_backs_out_after_detect_steps_then_drives_again():
    guard = StallRecovery(StallRecoveryConfig(detect_steps=3, backout_steps=4, backout_speed=0.5), batch_size=1)
    sent = [guard(FORWARD, STILL)[0] for _ in range(9)]
    # step 0 has no forward command before it; steps 1-3 are stalled (the 3rd starts the back-out at step 3)
    for t in range(3):
        np.testing.assert_allclose(sent[t], FORWARD[0])
    for t in range(3, 7):
        np.testing.assert_allclose(sent[t], [-0.5, 0.0, 0.3])  # straight back, the follower's yaw rate kept
    np.testing.assert_allclose(sent[7], FORWARD[0])  # after the back-out the follower drives again
    guard.reset()
    np.testing.assert_allclose(guard(FORWARD, STILL)[0], FORWARD[0])  # reset forgets the last command


def test_a_moving_base_or_a_stop_never_backs_out_and_envs_are_independent():
    guard = StallRecovery(StallRecoveryConfig(), batch_size=2)
    cmd = np.array([[0.8, 0.0, 0.0], [0.8, 0.0, 0.0]])
    measured = np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0]])  # env 0 held, env 1 moving
    out = np.stack([guard(cmd, measured) for _ in range(5)])  # (T, B, 3)
    assert (out[:, 1, 0] == 0.8).all()
    assert out[4, 0, 0] == -0.5 and out[3, 0, 0] == -0.5 and out[2, 0, 0] == 0.8
    still = StallRecovery(StallRecoveryConfig(), batch_size=1)
    stop = np.array([[0.1, 0.0, 0.0]])  # below command_min: creeping, not driving
    assert all(still(stop, STILL)[0, 0] == 0.1 for _ in range(10))


@pytest.mark.parametrize(
    ("cmd", "measured", "match"),
    [
        (np.zeros((2, 3)), np.zeros((1, 3)), "expects \\(B, 3\\) commands"),
        (np.zeros((1, 3)), np.array([[np.nan, 0.0, 0.0]]), "measured velocity must be finite"),
    ],
)
def test_bad_input_is_refused(cmd, measured, match):
    with pytest.raises(ValueError, match=match):
        StallRecovery(StallRecoveryConfig(), batch_size=1)(cmd, measured)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="detect_steps >= 1"):
        StallRecoveryConfig(detect_steps=0)
    with pytest.raises(ValueError, match="stall_<name>.*speed_max must be a finite number > 0"):
        tiny_config(stall_backout_steps=4, stall_speed_max=float("nan"))
    assert tiny_config().stall_recovery() is None  # off by default: the paper's policy alone


def test_the_policy_backs_out_of_what_holds_it():
    torch.manual_seed(0)
    b, k = 2, 4
    cfg = tiny_config(num_slots=k, history_len=4, num_waypoints=4, fallback_stop=False, stall_backout_steps=2)
    policy = RefertrackPolicy(cfg).eval()
    ep = episode(0, 6, b, k, n_valid=3)
    policy.reset()
    plain = RefertrackPolicy(tiny_config(num_slots=k, history_len=4, num_waypoints=4, fallback_stop=False)).eval()
    plain.load_state_dict(policy.state_dict())
    plain.reset()
    held = torch.zeros(b, 3)  # the base never moves
    with torch.no_grad():
        first = policy.select_action(stream_obs(ep, 0, {schema.STATE_KEY: held}))
        ref = plain.select_action(stream_obs(ep, 0, {schema.STATE_KEY: held}))
        torch.testing.assert_close(first, ref)  # nothing stalled yet
        policy.stall.last_command[:] = [1.0, 0.0, 0.0]  # as if both envs had been sent forward and not moved
        policy.stall.stalled[:] = cfg.stall_detect_steps - 1
        out = policy.select_action(stream_obs(ep, 1, {schema.STATE_KEY: held}))
        ref = plain.select_action(stream_obs(ep, 1, {schema.STATE_KEY: held}))
    torch.testing.assert_close(out[:, 0], torch.full((b,), -cfg.stall_backout_speed))
    torch.testing.assert_close(out[:, 2], ref[:, 2])  # the policy's own yaw rate
    policy.reset()
    assert policy.stall is None
    with pytest.raises(ValueError, match="stall_backout_steps=2 needs 'observation.state'"):
        policy.select_action(stream_obs(ep, 0, {schema.STATE_KEY: None}))


def test_a_baseline_with_stall_recovery_backs_out_too():
    ctrl = WithStallRecovery(ConstantFollower([1.0, 0.0, 0.2]))
    obs = {"agent_pos": np.zeros(3, dtype=np.float32)}
    ctrl.reset(obs, None)
    sent = [ctrl.act(obs, None)[0] for _ in range(5)]
    assert [float(s[0]) for s in sent] == [1.0, 1.0, 1.0, -0.5, -0.5]
    assert {"ibvs_stall", "servo_stall"} <= set(BASELINES)
