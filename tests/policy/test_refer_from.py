"""refer_from='ground_truth': select_action refers to the catalog row equal to observation.target.box (<NO_EXIST>
when it is zeros), whatever the logits say, and its waypoints and TVBI follow that row; refer_fix limits that to the
named kinds of wrong referral, and refer_override_scope='plan' to the waypoints; bad uses are refused."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.bench.eval import parse_method_spec
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4


def _policy(refer_from: str, **fields) -> RefertrackPolicy:
    torch.manual_seed(0)
    cfg = tiny_config(num_slots=K, history_len=H, num_waypoints=M, refer_from=refer_from, **fields)
    policy = RefertrackPolicy(cfg)
    policy.eval().reset()
    return policy


def _boxes(ep: dict, step: int) -> torch.Tensor:
    """(B, K, 4) the step's catalog with every row a box (the empty rows moved off zero)."""
    return ep["boxes"][step] + 0.3 * (ep["boxes"][step].abs().sum(-1, keepdim=True) == 0)


def _obs(ep: dict, step: int, target_box: torch.Tensor | None) -> dict:
    obs = {
        schema.IMAGE_KEY: ep["images"][step],
        schema.CATALOG_BOXES_KEY: _boxes(ep, step),
        schema.CATALOG_VALID_KEY: torch.ones(B, K),
        schema.STATE_KEY: ep["state"][step],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    if target_box is not None:
        obs[schema.TARGET_BOX_KEY] = target_box
    return obs


def _other_row(ep: dict) -> tuple[RefertrackPolicy, torch.Tensor, torch.Tensor]:
    """The plain policy after step 0, a (B,) row it did not pick and that row's (B, 4) box."""
    plain = _policy("model")
    plain.select_action(_obs(ep, 0, None))
    other = (plain.last_output["slot"] + 1) % K  # (B,)
    return plain, other, _boxes(ep, 0)[torch.arange(B), other]


def test_the_true_row_is_referred_and_drives_the_waypoints():
    ep = episode(0, 2, B, K, n_valid=K)
    plain, wanted, truth = _other_row(ep)
    forced = _policy("ground_truth")
    forced.select_action(_obs(ep, 0, truth))
    assert torch.equal(forced.last_output["slot"], wanted)
    assert torch.equal(forced.last_output["box"], truth)
    assert torch.equal(forced.last_output["refer_logits"], plain.last_output["refer_logits"])  # same model
    assert not torch.allclose(forced.last_output["waypoints"], plain.last_output["waypoints"])
    forced.select_action(_obs(ep, 1, torch.zeros(B, 4)))  # the target is in no row: <NO_EXIST>
    assert (forced.last_output["slot"] == K).all()


def test_refer_fix_corrects_only_the_named_kinds_of_wrong_referral():
    # the model's slots and the true ones for B = 5 envs, K meaning <NO_EXIST>: right, declined a shown target,
    # another row while it is shown, a row while it is hidden, right <NO_EXIST>
    model = torch.tensor([1, K, 2, 3, K])
    true = torch.tensor([1, 0, 0, K, K])
    wanted = {
        "declined": [1, 0, 2, 3, K],
        "other_shown": [1, K, 0, 3, K],
        "other_hidden": [1, K, 2, K, K],
        "declined+other_shown": [1, 0, 0, 3, K],
        "declined+other_shown+other_hidden": [1, 0, 0, K, K],
    }
    for kinds, slots in wanted.items():
        fixed = _policy("ground_truth", refer_fix=kinds)._fixed_slot(model, true)
        assert fixed.tolist() == slots, kinds


def test_refer_fix_leaves_the_models_referral_in_closed_loop():
    ep = episode(0, 2, B, K, n_valid=K)
    plain, other, truth = _other_row(ep)
    declined_only = _policy("ground_truth", refer_fix="declined")
    declined_only.select_action(_obs(ep, 0, truth))  # the model referred to another row: not a decline, kept
    assert torch.equal(declined_only.last_output["slot"], plain.last_output["slot"])
    assert torch.allclose(declined_only.last_output["waypoints"], plain.last_output["waypoints"])
    shown = _policy("ground_truth", refer_fix="other_shown")
    shown.select_action(_obs(ep, 0, truth))
    assert torch.equal(shown.last_output["slot"], other)


def test_plan_scope_steers_the_waypoints_on_the_true_row_and_keeps_the_models_referral():
    ep = episode(0, 2, B, K, n_valid=K)
    plain, wanted, truth = _other_row(ep)
    forced = _policy("ground_truth")
    forced.select_action(_obs(ep, 0, truth))
    planned = _policy("ground_truth", refer_override_scope="plan")
    planned.select_action(_obs(ep, 0, truth))
    out = planned.last_output
    assert torch.equal(out["slot"], plain.last_output["slot"])  # the reported referral: the model's
    assert torch.equal(out["tvbi_box"], plain.last_output["box"])  # and so the TVBI queue's box
    assert torch.equal(out["plan_slot"], wanted)
    assert torch.equal(out["plan_box"], truth)
    assert torch.allclose(out["waypoints"], forced.last_output["waypoints"])  # planned on the true row
    assert not torch.allclose(out["waypoints"], plain.last_output["waypoints"])


def test_a_missing_target_box_or_no_refer_cot_is_refused():
    ep = episode(1, 1, B, K, n_valid=K)
    with pytest.raises(ValueError, match="expose_target_box"):
        _policy("ground_truth").select_action(_obs(ep, 0, None))
    with pytest.raises(ValueError, match="refer_from must be one of"):
        tiny_config(refer_from="oracle")
    with pytest.raises(ValueError, match="needs use_refer_cot"):
        tiny_config(refer_from="ground_truth", use_refer_cot=False, use_tvbi=False)
    with pytest.raises(ValueError, match="refer_fix must be '\\+'-joined kinds of"):
        tiny_config(refer_from="ground_truth", refer_fix="declined+hidden")
    with pytest.raises(ValueError, match="needs refer_from='ground_truth'"):
        tiny_config(refer_fix="declined")
    with pytest.raises(ValueError, match="refer_override_scope must be one of"):
        tiny_config(refer_from="ground_truth", refer_override_scope="queue")
    with pytest.raises(ValueError, match="it needs one of them on"):
        tiny_config(refer_override_scope="plan")


def test_the_bench_switch_names_the_row(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    name, target, tvbi, switches = parse_method_spec(f"{tmp_path}@refer_from=ground_truth")
    assert (target, tvbi, switches) == (str(tmp_path), "referred", {"refer_from": "ground_truth"})
    assert name.endswith("_refer_fromground_truth")
