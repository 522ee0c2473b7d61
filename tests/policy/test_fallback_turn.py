"""fallback_turn_rate: after a <NO_EXIST> answer the robot turns in place towards the side of the frame where it last
referred to someone, instead of standing still; never referred yet, or the rate 0 (the paper's stop): it stands.
Without the stop it turns so on the plan's forward speed; fallback_max_speed clips that speed while nobody is
referred."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4
RATE = 0.8


def _policy(rate: float = 0.0, stop: bool = True, cap: float = 0.0) -> RefertrackPolicy:
    torch.manual_seed(0)
    config = tiny_config(
        num_slots=K,
        history_len=H,
        num_waypoints=M,
        fallback_turn_rate=rate,
        fallback_stop=stop,
        fallback_max_speed=cap,
    )
    return RefertrackPolicy(config).eval()


def _obs(ep: dict, step: int, empty: bool) -> dict:
    valid = torch.zeros_like(ep["valid"][step]) if empty else ep["valid"][step]  # empty: only <NO_EXIST> is allowed
    return {
        schema.IMAGE_KEY: ep["images"][step],
        schema.CATALOG_BOXES_KEY: ep["boxes"][step],
        schema.CATALOG_VALID_KEY: valid,
        schema.STATE_KEY: ep["state"][step],
        schema.TASK_KEY: INSTRUCTIONS,
    }


def test_no_exist_turns_towards_the_last_referred_side():
    policy, ep = _policy(RATE), episode(0, 3, B, K, n_valid=3)
    policy.reset()
    never = policy.select_action(_obs(ep, 0, empty=True))  # (B, 3): nobody referred yet
    torch.testing.assert_close(never, torch.zeros(B, 3))
    policy.last_seen_cx = torch.tensor([0.2, 0.9])  # row 0 last saw someone on the left, row 1 on the right
    turn = policy.select_action(_obs(ep, 1, empty=True))
    torch.testing.assert_close(turn, torch.tensor([[0.0, 0.0, RATE], [0.0, 0.0, -RATE]]))
    assert policy.last_output["stop"].all()


def test_a_referral_records_its_box_centre_and_rate_zero_stands_still():
    policy, ep = _policy(RATE), episode(1, 3, B, K, n_valid=3)
    policy.reset()
    policy.select_action(_obs(ep, 0, empty=False))
    slot, box = policy.last_output["slot"], policy.last_output["box"]
    assert (slot < K).any()  # someone was referred, so the centre is a number there
    centre = torch.where(slot < K, 0.5 * (box[:, 0] + box[:, 2]), torch.full((B,), float("nan")))
    torch.testing.assert_close(policy.last_seen_cx, centre, equal_nan=True)
    still = _policy(0.0)
    still.reset()
    still.last_seen_cx = torch.tensor([0.2, 0.9])
    torch.testing.assert_close(still.select_action(_obs(ep, 1, empty=True)), torch.zeros(B, 3))


def test_a_negative_rate_is_refused():
    with pytest.raises(ValueError, match="fallback_turn_rate must be >= 0"):
        tiny_config(fallback_turn_rate=-0.5)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="fallback_max_speed must be finite m/s >= 0"):
            tiny_config(fallback_max_speed=bad)


def test_without_the_stop_the_turn_rides_on_the_plan():
    ep = episode(0, 3, B, K, n_valid=3)
    turning, plain = _policy(RATE, stop=False), _policy(stop=False)
    plain.load_state_dict(turning.state_dict())
    for policy in (turning, plain):
        policy.reset()
        policy.last_seen_cx = torch.tensor([0.2, float("nan")])  # row 0 last saw someone on the left; row 1 never
    with torch.no_grad():
        got, want = turning.select_action(_obs(ep, 1, empty=True)), plain.select_action(_obs(ep, 1, empty=True))
    torch.testing.assert_close(got[:, :2], want[:, :2])  # the plan's speeds
    torch.testing.assert_close(got[0, 2], torch.tensor(RATE))  # turning left
    torch.testing.assert_close(got[1, 2], want[1, 2])  # never referred: the plan's yaw rate


def test_max_speed_clips_the_command_only_while_nobody_is_referred():
    ep = episode(2, 2, B, K, n_valid=3)
    capped, free = _policy(stop=False, cap=0.05), _policy(stop=False)
    free.load_state_dict(capped.state_dict())
    for empty in (True, False):
        capped.reset(), free.reset()
        with torch.no_grad():
            got, want = capped.select_action(_obs(ep, 0, empty)), free.select_action(_obs(ep, 0, empty))
        nobody = capped.last_output["slot"] == K  # (B,)
        torch.testing.assert_close(got[:, 2], want[:, 2])  # the yaw rate is never touched
        torch.testing.assert_close(got[~nobody], want[~nobody])  # a referral: the plan's command as it is
        torch.testing.assert_close(got[nobody, :2], want[nobody, :2].clamp(-0.05, 0.05))
        if empty:
            assert nobody.all() and (want[:, :2].abs() > 0.05).any()  # the clip changed something
