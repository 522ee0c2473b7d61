"""fallback_turn_rate: after a <NO_EXIST> answer the robot turns in place towards the side of the frame where it last
referred to someone, instead of standing still; never referred yet, or the rate 0 (the paper's stop): it stands."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4
RATE = 0.8


def _policy(rate: float) -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, fallback_turn_rate=rate)).eval()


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
