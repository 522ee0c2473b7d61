"""refer_min_prob: a referral whose row the refer softmax gives less than the threshold becomes <NO_EXIST>; at or
above it, and at 0, the pick is the plain argmax."""

from pathlib import Path

import pytest
import torch
from refertrack_testlib import episode, stream_obs, tiny_config

from lerobot_refertrack.bench.eval import parse_method_spec
from lerobot_refertrack.policy import RefertrackPolicy

B, K = 2, 4
CHECKPOINT = Path(__file__).parents[2] / "checkpoints" / "refertrack_tiny_v5"


def _policy(threshold: float) -> RefertrackPolicy:
    torch.manual_seed(0)
    config = tiny_config(num_slots=K, history_len=4, num_waypoints=4, fallback_stop=False, refer_min_prob=threshold)
    return RefertrackPolicy(config).eval()


def test_a_weak_referral_becomes_no_exist():
    ep = episode(0, 1, B, K, n_valid=K)
    ep["valid"][:] = 1.0  # every row a person: the argmax picks one
    ep["boxes"] = ep["boxes"] + 0.3 * (ep["boxes"].abs().sum(-1, keepdim=True) == 0)
    plain = _policy(0.0)
    with torch.no_grad():
        plain.select_action(stream_obs(ep, 0))
    slot = plain.last_output["slot"]
    probs = plain.last_output["refer_logits"].float().softmax(-1)  # (B, K+1)
    chosen = probs.gather(1, slot[:, None])[:, 0]  # (B,)
    assert (slot < K).any(), "the test needs a referral to a person"
    for threshold, expected in (
        (float(chosen.min()) * 0.999, slot),  # every pick at or above it: unchanged
        (min(float(chosen.max()) * 1.001, 0.999), torch.full_like(slot, K)),  # every person pick below it
    ):
        policy = _policy(threshold)
        with torch.no_grad():
            policy.select_action(stream_obs(ep, 0))
        assert torch.equal(policy.last_output["slot"], torch.where(slot < K, expected, slot))
        assert torch.equal(policy.last_output["refer_logits"], plain.last_output["refer_logits"])  # logits untouched


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_a_threshold_outside_zero_one_is_refused(bad):
    with pytest.raises(ValueError, match="refer_min_prob must be in \\[0, 1\\)"):
        tiny_config(refer_min_prob=bad)


def test_eval_spells_it():
    _, target, _, switches = parse_method_spec(f"{CHECKPOINT}@refer_min_prob=0.6")
    assert target == str(CHECKPOINT) and switches == {"refer_min_prob": 0.6}
