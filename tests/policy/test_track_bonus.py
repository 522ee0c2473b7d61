"""refer_track_bonus: the refer logit of the catalog row holding the last referred tracker id is raised by the bonus,
so the referral sticks to a track; the id is kept through <NO_EXIST>, an invalid row never wins, 0 is the argmax."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4
TRACK_IDS = torch.tensor([[10, 11, 12, 13], [20, 21, 22, 23]])  # (B, K)


def _policy(bonus: float) -> RefertrackPolicy:
    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, refer_track_bonus=bonus))
    policy.eval().reset()
    return policy


def _obs(ep: dict, step: int, valid: torch.Tensor, track_ids: bool = True) -> dict:
    obs = {
        schema.IMAGE_KEY: ep["images"][step],
        schema.CATALOG_BOXES_KEY: ep["boxes"][step] + 0.3 * (ep["boxes"][step].abs().sum(-1, keepdim=True) == 0),
        schema.CATALOG_VALID_KEY: valid,
        schema.STATE_KEY: ep["state"][step],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    if track_ids:
        obs[schema.CATALOG_TRACK_ID_KEY] = TRACK_IDS
    return obs


def test_the_bonus_moves_the_referral_to_the_last_track_and_keeps_it_through_no_exist():
    ep, full = episode(0, 3, B, K, n_valid=K), torch.ones(B, K)
    plain = _policy(0.0)
    plain.select_action(_obs(ep, 0, full))
    wanted = (plain.last_output["slot"] + 1) % K  # (B,) a row the plain argmax did not pick
    sticky = _policy(1e4)
    sticky.last_track_id = TRACK_IDS[torch.arange(B), wanted]
    sticky.select_action(_obs(ep, 0, full))
    assert torch.equal(sticky.last_output["slot"], wanted)
    assert torch.equal(sticky.last_output["track_id"], TRACK_IDS[torch.arange(B), wanted])
    sticky.select_action(_obs(ep, 1, torch.zeros(B, K)))  # nobody in the catalog: <NO_EXIST>, the id is kept
    assert (sticky.last_output["slot"] == K).all()
    assert torch.equal(sticky.last_track_id, TRACK_IDS[torch.arange(B), wanted])
    sticky.select_action(_obs(ep, 2, full))
    assert torch.equal(sticky.last_output["slot"], wanted)


def test_an_invalid_row_never_wins_and_no_bonus_or_no_ids_is_the_plain_argmax():
    ep, full = episode(1, 2, B, K, n_valid=K), torch.ones(B, K)
    plain = _policy(0.0)
    plain.select_action(_obs(ep, 0, full))
    wanted = (plain.last_output["slot"] + 1) % K
    valid = full.clone()
    valid[torch.arange(B), wanted] = 0.0  # the remembered person's row is padding this frame
    sticky = _policy(1e4)
    sticky.last_track_id = TRACK_IDS[torch.arange(B), wanted]
    sticky.select_action(_obs(ep, 0, valid))
    assert (sticky.last_output["slot"] != wanted).all()
    for policy, track_ids in ((_policy(0.0), True), (_policy(1e4), False)):
        policy.last_track_id = TRACK_IDS[torch.arange(B), wanted]
        policy.select_action(_obs(ep, 0, full, track_ids))
        assert torch.equal(policy.last_output["slot"], plain.last_output["slot"])


@pytest.mark.parametrize("bonus", [-1.0, float("nan")])
def test_a_negative_or_nan_bonus_is_refused(bonus):
    with pytest.raises(ValueError, match="refer_track_bonus must be >= 0"):
        tiny_config(refer_track_bonus=bonus)


def test_a_policy_acts_before_any_reset_and_remembers_the_track():
    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, refer_track_bonus=2.0)).eval()
    ep = episode(2, 1, B, K, n_valid=K)
    policy.select_action(_obs(ep, 0, torch.ones(B, K)))  # no reset() first, as a server's first frame
    assert torch.equal(policy.last_track_id, policy.last_output["track_id"])
