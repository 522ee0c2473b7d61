"""refer_gate_min_cos: the appearance gate keeps the mean RoI direction of an episode's first referrals and declines a
later referral that does not look like it; <NO_EXIST> and the first referrals pass; reset forgets; bad values named."""

import math

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.appearance_gate import AppearanceGate

K, D = 3, 4
A, B_, C = torch.eye(D)[0], torch.eye(D)[1], torch.eye(D)[2]


def _roi(*rows: torch.Tensor) -> torch.Tensor:
    """One env's (1, K, D) RoI tokens from K row vectors."""
    return torch.stack(rows).unsqueeze(0)


def test_first_referrals_build_the_template_and_later_unlike_ones_are_declined():
    gate = AppearanceGate(min_cos=0.8, template_steps=2, batch_size=1)
    roi = _roi(A, B_, 0.9 * A + 0.1 * B_)
    for _ in range(2):  # the template: row 0 twice (never declined, no cosine yet)
        slot, cos = gate(torch.tensor([0]), roi)
        assert slot.tolist() == [0] and math.isnan(cos.item())
    slot, cos = gate(torch.tensor([1]), roi)  # B_ is orthogonal to the template
    assert slot.tolist() == [K] and cos.item() == pytest.approx(0.0)
    slot, cos = gate(torch.tensor([2]), roi)  # mostly A: kept
    assert slot.tolist() == [2] and cos.item() > 0.8
    slot, cos = gate(torch.tensor([K]), roi)  # <NO_EXIST> stays, with no cosine
    assert slot.tolist() == [K] and math.isnan(cos.item())


def test_the_template_is_per_env_and_reset_forgets_it():
    gate = AppearanceGate(min_cos=0.5, template_steps=1, batch_size=2)
    roi = torch.stack([torch.stack([A, C, B_]), torch.stack([C, A, B_])])  # (2, K, D)
    gate(torch.tensor([0, 0]), roi)  # env 0's template is A, env 1's is C
    slot, _ = gate(torch.tensor([1, 1]), roi)  # C for env 0 (declined), A for env 1 (declined)
    assert slot.tolist() == [K, K]
    slot, _ = gate(torch.tensor([0, 0]), roi)
    assert slot.tolist() == [0, 0]
    gate.reset()
    gate(torch.tensor([1, 1]), roi)  # new templates: C and A
    slot, _ = gate(torch.tensor([1, 0]), roi)
    assert slot.tolist() == [1, K]


@pytest.mark.parametrize(
    ("min_cos", "steps", "match"),
    [(0.0, 5, "min_cos"), (1.0, 5, "min_cos"), (float("nan"), 5, "min_cos"), (0.5, 0, "template_steps")],
)
def test_bad_gate_values_are_named(min_cos, steps, match):
    with pytest.raises(ValueError, match=match):
        AppearanceGate(min_cos, steps, 1)


def test_a_batch_of_another_size_is_refused():
    gate = AppearanceGate(0.5, 1, batch_size=2)
    with pytest.raises(ValueError, match="holds 2 envs"):
        gate(torch.tensor([0]), _roi(A, B_, C))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (dict(refer_gate_min_cos=1.5), "refer_gate_min_cos must be in"),
        (dict(refer_gate_min_cos=0.5, catalog_appearance="none"), "catalog_appearance='roi'"),
        (dict(refer_gate_template_steps=0), "refer_gate_template_steps must be >= 1"),
    ],
)
def test_bad_config_values_are_named(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)


def test_the_policy_declines_exactly_the_referrals_below_the_gate():
    b, k, steps, min_cos = 2, 4, 6, 0.999
    torch.manual_seed(0)
    policy = RefertrackPolicy(
        tiny_config(num_slots=k, history_len=4, refer_gate_min_cos=min_cos, refer_gate_template_steps=1)
    ).eval()
    policy.reset()
    ep, declined = episode(0, steps, b, k, n_valid=k), 0
    for t in range(steps):
        obs = {
            schema.IMAGE_KEY: ep["images"][t],
            schema.CATALOG_BOXES_KEY: ep["boxes"][t],
            schema.CATALOG_VALID_KEY: torch.ones(b, k),
            schema.STATE_KEY: ep["state"][t],
            schema.TASK_KEY: INSTRUCTIONS,
        }
        policy.select_action(obs)
        out = policy.last_output
        argmax, cos = out["refer_logits"].argmax(-1), out["gate_cos"]  # (B,), (B,)
        if t == 0:
            assert torch.isnan(cos).all()  # the first referral is the template
        low = ~torch.isnan(cos) & (cos < min_cos)
        assert torch.equal(out["slot"], torch.where(low, torch.full_like(argmax, k), argmax))
        assert (out["box"][low] == 0).all()  # a declined referral carries no box (TVBI, planner)
        declined += int(low.sum())
    assert declined > 0  # random frames of random people: their RoI tokens differ beyond 0.999


def test_the_gate_is_an_evaluation_switch():
    from lerobot_refertrack.bench.eval import split_switches

    _, switches = split_switches("g=ckpt@refer_gate_min_cos=0.7@refer_gate_template_steps=3")
    assert switches == {"refer_gate_min_cos": 0.7, "refer_gate_template_steps": 3}
    cfg = tiny_config()
    for key, value in switches.items():
        setattr(cfg, key, value)
    cfg.check_evaluation_fields()  # valid
    cfg.refer_gate_min_cos = -0.2
    with pytest.raises(ValueError, match="refer_gate_min_cos must be in"):
        cfg.check_evaluation_fields()
