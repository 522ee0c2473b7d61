"""The referral checks of evaluation and deployment. refer_gate_min_cos: the appearance gate keeps the mean RoI
direction of an episode's first referrals and declines a later referral that does not look like it; <NO_EXIST>, the
first referrals and (refer_gate_keep_track) the continuing track pass; templates are per env. refer_reid_weight: the
same template lifts the logits of the rows that look like it. refer_switch_delay_steps: no change of track while the
last referred one is briefly gone. refer_hold: a <NO_EXIST> answer kept on the last referred track's row or on the
row at the motion prior's prediction. refer_none_bias: <NO_EXIST>'s logit offset. Bad values named."""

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


def test_the_template_is_per_env():
    gate = AppearanceGate(min_cos=0.5, template_steps=1, batch_size=2)
    roi = torch.stack([torch.stack([A, C, B_]), torch.stack([C, A, B_])])  # (2, K, D)
    gate(torch.tensor([0, 0]), roi)  # env 0's template is A, env 1's is C
    slot, _ = gate(torch.tensor([1, 1]), roi)  # C for env 0 (declined), A for env 1 (declined)
    assert slot.tolist() == [K, K]
    slot, _ = gate(torch.tensor([0, 0]), roi)
    assert slot.tolist() == [0, 0]


def test_keep_passes_an_unlike_referral():
    gate = AppearanceGate(min_cos=0.8, template_steps=1, batch_size=2)
    roi = torch.stack([_roi(A, B_, C)[0]] * 2)  # (2, K, D)
    gate(torch.tensor([0, 0]), roi)  # both templates: A
    slot, cos = gate(torch.tensor([1, 1]), roi, keep=torch.tensor([True, False]))
    assert slot.tolist() == [1, K] and cos.tolist() == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize(
    ("min_cos", "steps", "match"),
    [(-0.1, 5, "min_cos"), (1.0, 5, "min_cos"), (float("nan"), 5, "min_cos"), (0.5, 0, "template_steps")],
)
def test_bad_gate_values_are_named(min_cos, steps, match):
    with pytest.raises(ValueError, match=match):
        AppearanceGate(min_cos, steps, 1)


def test_row_cosines_wait_for_the_template_and_skip_padding():
    gate = AppearanceGate(min_cos=0.0, template_steps=2, batch_size=1)  # 0: a template, no declines
    roi, valid = _roi(A, 0.6 * A + 0.8 * B_, C), torch.tensor([[1.0, 1.0, 0.0]])
    assert torch.isnan(gate.row_cosines(roi, valid)).all()  # no template yet
    gate(torch.tensor([0]), roi)
    assert torch.isnan(gate.row_cosines(roi, valid)).all()  # one referral of two
    gate(torch.tensor([0]), roi)
    cos = gate.row_cosines(roi, valid)[0]
    assert cos[:2].tolist() == pytest.approx([1.0, 0.6]) and math.isnan(cos[2].item())
    slot, c = gate(torch.tensor([1]), _roi(A, C, B_))  # orthogonal to the template, and not declined at min_cos 0
    assert slot.tolist() == [1] and c.item() == pytest.approx(0.0)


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
        (dict(refer_gate_keep_track=True), "needs refer_gate_min_cos > 0"),
        (dict(refer_reid_weight=-1.0), "refer_reid_weight must be finite"),
        (dict(refer_reid_weight=float("nan")), "refer_reid_weight must be finite"),
        (dict(refer_reid_center=1.5), "refer_reid_center must be a cosine"),
        (dict(refer_reid_weight=5.0, catalog_appearance="none"), "refer_reid_weight > 0 reads"),
    ],
)
def test_bad_config_values_are_named(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)


B, NUM_SLOTS, STEPS, MIN_COS = 2, 4, 8, 0.999


def _obs(ep: dict, t: int, track_ids: bool = True) -> dict:
    """Step t of a test episode as a batch; rows carry tracker ids 10 + row."""
    obs = {
        schema.IMAGE_KEY: ep["images"][t],
        schema.CATALOG_BOXES_KEY: ep["boxes"][t],
        schema.CATALOG_VALID_KEY: torch.ones(B, NUM_SLOTS),
        schema.STATE_KEY: ep["state"][t],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    if track_ids:
        obs[schema.CATALOG_TRACK_ID_KEY] = 10 + torch.arange(NUM_SLOTS).expand(B, -1)
    return obs


def _gated_rollout(**overrides) -> list[dict]:
    """A tiny policy with the gate at MIN_COS on random frames; per step: argmax, cosines, slots, boxes and the track
    id referred to before the step."""
    torch.manual_seed(0)
    cfg = tiny_config(num_slots=NUM_SLOTS, history_len=4, refer_gate_min_cos=MIN_COS, refer_gate_template_steps=1)
    for key, value in overrides.items():
        setattr(cfg, key, value)
    policy = RefertrackPolicy(cfg).eval()
    policy.reset()
    ep, steps = episode(0, STEPS, B, NUM_SLOTS, n_valid=NUM_SLOTS), []
    for t in range(STEPS):
        before = None if policy.last_track_id is None else policy.last_track_id.clone()
        policy.select_action(_obs(ep, t))
        out = policy.last_output
        steps.append(dict(out, argmax=out["refer_logits"].argmax(-1), before=before))
    return steps


def test_the_policy_declines_exactly_the_referrals_below_the_gate():
    declined = 0
    for t, out in enumerate(_gated_rollout()):
        argmax, cos = out["argmax"], out["gate_cos"]  # (B,), (B,)
        if t == 0:
            assert torch.isnan(cos).all()  # the first referral is the template
        low = ~torch.isnan(cos) & (cos < MIN_COS)
        assert torch.equal(out["slot"], torch.where(low, torch.full_like(argmax, NUM_SLOTS), argmax))
        assert (out["box"][low] == 0).all()  # a declined referral carries no box (TVBI, planner)
        declined += int(low.sum())
    assert declined > 0  # random frames of random people: their RoI tokens differ beyond 0.999


def test_keep_track_declines_only_a_change_of_track():
    declined = kept = 0
    for out in _gated_rollout(refer_gate_keep_track=True)[1:]:
        argmax, cos = out["argmax"], out["gate_cos"]
        low = ~torch.isnan(cos) & (cos < MIN_COS)
        same = (10 + argmax) == out["before"]  # (B,) the referral continues the last referred track
        assert torch.equal(out["slot"], torch.where(low & ~same, torch.full_like(argmax, NUM_SLOTS), argmax))
        declined += int((low & ~same).sum())
        kept += int((low & same).sum())
    assert declined > 0 and kept > 0  # both cases happened


def test_reid_bonus_moves_the_referral_to_the_row_like_the_first_referrals(monkeypatch):
    """Fixed refer logits favouring row 0 by 1 logit over the others: the template is the first referral (row 0);
    later the argmax is that of the logits plus weight * (row cosine - centre), which moves some referrals away
    from row 0 (random frames: the rows' cosines differ)."""
    weight, centre = 50.0, 0.5
    raw = torch.tensor([1.0, 0.0, 0.0, 0.0, -1.0]).expand(B, -1)  # (B, K+1): rows 0..3, <NO_EXIST>
    monkeypatch.setattr(RefertrackPolicy, "_refer_logits", lambda self, q, h, v: raw.clone())
    torch.manual_seed(0)
    reid = dict(refer_reid_weight=weight, refer_reid_center=centre, refer_gate_template_steps=1)
    cfg = tiny_config(num_slots=NUM_SLOTS, history_len=4, **reid)
    policy = RefertrackPolicy(cfg).eval()
    policy.reset()
    ep, moved = episode(0, STEPS, B, NUM_SLOTS, n_valid=NUM_SLOTS), 0
    for t in range(STEPS):
        policy.select_action(_obs(ep, t))
        out = policy.last_output
        cos = out["reid_cos"]  # (B, K)
        if t == 0:
            assert torch.isnan(cos).all() and out["slot"].tolist() == [0] * B  # the template: row 0
            continue
        assert not torch.isnan(cos).any()
        expected = raw.clone()
        expected[:, :NUM_SLOTS] += weight * (cos - centre)
        assert torch.allclose(out["refer_logits"], expected)
        assert torch.equal(out["slot"], expected.argmax(-1))
        moved += int((out["slot"] != 0).sum())
    assert moved > 0


def test_keep_track_without_tracker_ids_is_refused():
    policy = RefertrackPolicy(
        tiny_config(num_slots=NUM_SLOTS, history_len=4, refer_gate_min_cos=MIN_COS, refer_gate_keep_track=True)
    ).eval()
    with pytest.raises(ValueError, match="refer_gate_keep_track=True needs the tracker ids"):
        policy.select_action(_obs(episode(0, 1, B, NUM_SLOTS, n_valid=NUM_SLOTS), 0, track_ids=False))


@pytest.mark.parametrize(
    ("field", "bad", "match"),
    [
        ("refer_gate_min_cos", -0.2, "refer_gate_min_cos must be in"),
        ("refer_motion_max_gap", 0, r"refer_motion_\* fields.*max_gap must be >= 1"),
        ("floor_box_margin", 2.0, "box_margin"),
        ("refer_hold", "both", "refer_hold must be one of"),
        ("refer_hold_min_score", 1.5, "refer_hold_min_score must be"),
        ("refer_none_bias", float("inf"), "refer_none_bias must be"),
    ],
)
def test_the_referral_checks_are_evaluation_switches(field, bad, match):
    """The gate, the re-identification bonus, the motion prior (policy/motion_prior.py) and the floor scan's box
    margin parse as refertrack-bench eval switches, and a bad value is named after the override."""
    from lerobot_refertrack.bench.eval import split_switches

    _, switches = split_switches(
        "g=ckpt@refer_gate_min_cos=0.7@refer_gate_template_steps=3@refer_gate_keep_track=true"
        "@refer_reid_weight=10@refer_reid_center=0.6@refer_motion_weight=4@refer_motion_center=0.8"
        "@refer_motion_sigma=0.3@refer_motion_sigma_growth=0.05@refer_motion_smoothing=0.7@refer_motion_max_gap=6"
        "@floor_box_margin=0.5@refer_hold=motion@refer_hold_min_score=0.4@refer_none_bias=-2"
    )
    assert switches == {
        "refer_gate_min_cos": 0.7,
        "refer_gate_template_steps": 3,
        "refer_gate_keep_track": True,
        "refer_reid_weight": 10.0,
        "refer_reid_center": 0.6,
        "refer_motion_weight": 4.0,
        "refer_motion_center": 0.8,
        "refer_motion_sigma": 0.3,
        "refer_motion_sigma_growth": 0.05,
        "refer_motion_smoothing": 0.7,
        "refer_motion_max_gap": 6,
        "floor_box_margin": 0.5,
        "refer_hold": "motion",
        "refer_hold_min_score": 0.4,
        "refer_none_bias": -2.0,
    }
    cfg = tiny_config()
    for key, value in switches.items():
        setattr(cfg, key, value)
    cfg.check_evaluation_fields()  # valid
    setattr(cfg, field, bad)
    with pytest.raises(ValueError, match=match):
        cfg.check_evaluation_fields()


def test_switch_delay_declines_a_change_of_track_while_the_last_one_is_briefly_gone():
    n = 2
    torch.manual_seed(1)
    policy = RefertrackPolicy(tiny_config(num_slots=NUM_SLOTS, history_len=4, refer_switch_delay_steps=n)).eval()
    policy.reset()
    ep, held, lost = episode(3, STEPS, B, NUM_SLOTS, n_valid=NUM_SLOTS), 0, torch.zeros(B, dtype=torch.long)
    for t in range(STEPS):
        obs = _obs(ep, t)
        last = policy.last_track_id
        if last is not None and t < 4:  # the referred track vanishes for steps 1-3: its row gets a new id
            ids = obs[schema.CATALOG_TRACK_ID_KEY].clone()
            obs[schema.CATALOG_TRACK_ID_KEY] = torch.where(ids == last[:, None], 99, ids)
        if last is not None:
            present = (obs[schema.CATALOG_TRACK_ID_KEY] == last[:, None]).any(1)
            lost = torch.where(present | (last < 0), 0, lost + 1)
        policy.select_action(obs)
        out = policy.last_output
        argmax = out["refer_logits"].argmax(-1)
        if last is None:
            assert torch.equal(out["slot"], argmax)
            continue
        chosen = obs[schema.CATALOG_TRACK_ID_KEY].gather(1, argmax.clamp(max=NUM_SLOTS - 1)[:, None])[:, 0]
        hold = (argmax < NUM_SLOTS) & (last >= 0) & (chosen != last) & (lost > 0) & (lost <= n)
        assert torch.equal(out["slot"], torch.where(hold, torch.full_like(argmax, NUM_SLOTS), argmax))
        held += int(hold.sum())
    assert held > 0  # a change of track was held


def test_switch_delay_needs_tracker_ids_and_a_sane_value():
    with pytest.raises(ValueError, match="refer_switch_delay_steps must be >= 0"):
        tiny_config(refer_switch_delay_steps=-1)
    policy = RefertrackPolicy(tiny_config(num_slots=NUM_SLOTS, history_len=4, refer_switch_delay_steps=3)).eval()
    policy.reset()
    with pytest.raises(ValueError, match="refer_switch_delay_steps=3 needs the tracker ids"):
        policy.select_action(_obs(episode(0, 1, B, NUM_SLOTS, n_valid=NUM_SLOTS), 0, track_ids=False))


def _held_rollout(monkeypatch, steps: list[dict], key: str = "slot", **fields) -> list[list]:
    """The policy's last_output[key] per step (the referred slots by default; "tvbi_box" gives boxes) over steps given
    as observation overrides, with refer logits fixed to row 2 on the first step and <NO_EXIST> after it (so every
    later referral is the hold's)."""
    first = torch.tensor([0.0, 0.0, 5.0, 0.0, 0.0]).expand(B, -1)  # (B, K+1): rows 0..3, <NO_EXIST>
    later = torch.tensor([0.0, 0.0, 0.0, 0.0, 5.0]).expand(B, -1)
    calls = iter([first] + [later] * (len(steps) - 1))
    monkeypatch.setattr(RefertrackPolicy, "_refer_logits", lambda self, q, h, v: next(calls).clone())
    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(num_slots=NUM_SLOTS, history_len=4, **fields)).eval()
    policy.reset()
    ep, slots = episode(0, len(steps), B, NUM_SLOTS, n_valid=NUM_SLOTS), []
    for t, overrides in enumerate(steps):
        policy.select_action({**_obs(ep, t), **overrides})
        slots.append(policy.last_output[key].tolist())
    return slots


def test_hold_track_keeps_a_declined_referral_on_the_last_referred_track(monkeypatch):
    ids = 10 + torch.arange(NUM_SLOTS).expand(B, -1)  # row r holds id 10 + r: row 2 (id 12) is referred first
    moved = torch.tensor([[12, 10, 11, 13], [10, 11, 13, 12]])  # id 12 now in row 0 (env 0) and row 3 (env 1)
    gone = torch.tensor([[20, 21, 22, 23]] * B)  # id 12 in no row
    steps = [{schema.CATALOG_TRACK_ID_KEY: t} for t in (ids, moved, gone)]
    assert _held_rollout(monkeypatch, steps, refer_hold="track") == [[2, 2], [0, 3], [NUM_SLOTS, NUM_SLOTS]]
    assert _held_rollout(monkeypatch, steps) == [[2, 2], [NUM_SLOTS] * B, [NUM_SLOTS] * B]  # off: the answer
    plan = dict(refer_hold="track", refer_override_scope="plan")  # the hold moves only what is planned on
    assert _held_rollout(monkeypatch, steps, **plan) == [[2, 2], [NUM_SLOTS] * B, [NUM_SLOTS] * B]
    assert _held_rollout(monkeypatch, steps, key="plan_slot", **plan) == [[2, 2], [0, 3], [NUM_SLOTS] * B]
    queued = _held_rollout(monkeypatch, steps, key="tvbi_box", **plan)
    assert all(sum(queued[t][i]) == 0 for t in (1, 2) for i in range(B))  # the queue kept the refusals' zeros
    with pytest.raises(ValueError, match="refer_hold='track' needs the tracker ids"):
        _held_rollout(monkeypatch, [{}, {schema.CATALOG_TRACK_ID_KEY: None}], refer_hold="track")


def test_hold_motion_keeps_a_declined_referral_on_the_row_at_the_predicted_place(monkeypatch):
    box = torch.tensor([0.4, 0.3, 0.5, 0.7])  # the first referral's box (row 2), at rest: predicted there
    far = torch.tensor([[0.0, 0.0, 0.1, 0.1], [0.8, 0.0, 0.9, 0.1], [0.0, 0.8, 0.1, 0.9]])  # 3 rows far from it
    cat0 = torch.stack([far[0], far[1], box, far[2]]).expand(B, -1, -1)
    near = box + torch.tensor([0.02, 0.0, 0.02, 0.0])  # the same person a little to the right, now in row 1
    cat1 = torch.stack([far[0], near, far[1], far[2]]).expand(B, -1, -1)
    cat2 = torch.stack([far[0], far[1], far[2], far[1]]).expand(B, -1, -1)  # nobody near the prediction
    steps = [{schema.CATALOG_BOXES_KEY: c} for c in (cat0, cat1, cat2)]
    held = _held_rollout(monkeypatch, steps, refer_hold="motion", refer_hold_min_score=0.5)
    assert held == [[2, 2], [1, 1], [NUM_SLOTS, NUM_SLOTS]]
    strict = _held_rollout(monkeypatch, steps, refer_hold="motion", refer_hold_min_score=1.0)  # 0.02 off: < 1
    assert strict == [[2, 2], [NUM_SLOTS] * B, [NUM_SLOTS] * B]


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (dict(refer_hold="last"), "refer_hold must be one of"),
        (dict(refer_hold="track", use_refer_cot=False, use_tvbi=False), "needs use_refer_cot=True"),
        (dict(refer_hold_min_score=0.0), r"refer_hold_min_score must be a motion score in \(0, 1\]"),
        (dict(refer_hold_min_score=float("nan")), "refer_hold_min_score must be"),
    ],
)
def test_bad_hold_values_are_named(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)


def test_none_bias_refers_a_close_second_row_instead_of_no_exist(monkeypatch):
    """<NO_EXIST> leads row 1 by 1 logit: answered with no bias, row 1 with a bias of -2, <NO_EXIST> again at -0.5."""
    raw = torch.tensor([0.0, 2.0, 0.0, 0.0, 3.0]).expand(B, -1)  # (B, K+1): rows 0..3, <NO_EXIST>
    monkeypatch.setattr(RefertrackPolicy, "_refer_logits", lambda self, q, h, v: raw.clone())
    ep = episode(0, 1, B, NUM_SLOTS, n_valid=NUM_SLOTS)
    for bias, wanted in ((0.0, NUM_SLOTS), (-2.0, 1), (-0.5, NUM_SLOTS)):
        policy = RefertrackPolicy(tiny_config(num_slots=NUM_SLOTS, history_len=4, refer_none_bias=bias)).eval()
        policy.reset()
        policy.select_action(_obs(ep, 0))
        assert policy.last_output["slot"].tolist() == [wanted] * B, bias
        assert policy.last_output["refer_logits"][:, -1].tolist() == [3.0 + bias] * B
    with pytest.raises(ValueError, match="refer_none_bias must be a finite logit offset"):
        tiny_config(refer_none_bias=float("nan"))
    with pytest.raises(ValueError, match="refer_none_bias moves the referral"):
        tiny_config(refer_none_bias=-1.0, use_refer_cot=False, use_tvbi=False)
