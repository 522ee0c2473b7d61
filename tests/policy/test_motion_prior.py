"""refer_motion_weight: a constant-velocity model of the referred box scores each catalog row by its nearness to the
predicted place (Gaussian in units of the box height, wider as the prediction ages), and the policy adds
weight * (score - centre) to the rows' refer logits while the prediction is live. The prediction waits for a referral,
ages through <NO_EXIST>, dies after max_gap steps, and is per env; through a crossing of two look-alike boxes it
follows the one referred to. Bad values named."""

import math

import pytest
import torch
from refertrack_testlib import episode, stream_obs, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.motion_prior import MotionPrior


def _box(cx: float, cy: float = 0.5, h: float = 0.4, w: float = 0.1) -> torch.Tensor:
    """(4,) normalized xyxy around a centre."""
    return torch.tensor([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


def _refer(prior: MotionPrior, box: torch.Tensor) -> None:
    prior.update(torch.tensor([True]), box[None])


def test_the_prediction_continues_the_referred_box_at_its_velocity():
    prior = MotionPrior(sigma=0.5, smoothing=1.0, max_gap=5, batch_size=1)
    valid = torch.ones(1, 3)
    assert prior.row_scores(_box(0.3)[None, None].expand(1, 3, 4), valid).isnan().all()  # nothing referred yet
    _refer(prior, _box(0.30))
    _refer(prior, _box(0.34))  # 0.04 per step to the right
    h = 0.4
    rows = torch.stack([_box(0.38), _box(0.38 + 0.5 * h), _box(0.30)])[None]  # (1, 3, 4): predicted, +sigma*h, back
    score = prior.row_scores(rows, valid)[0]
    assert score[0].item() == pytest.approx(1.0)
    assert score[1].item() == pytest.approx(math.exp(-0.5))
    assert score[2].item() == pytest.approx(math.exp(-0.5 * (0.08 / h / 0.5) ** 2))
    prior.update(torch.tensor([False]), torch.zeros(1, 4))  # <NO_EXIST>: two steps after the last referral now
    assert prior.row_scores(_box(0.42)[None, None], torch.ones(1, 1)).item() == pytest.approx(1.0)
    assert prior.row_scores(_box(0.42)[None, None], torch.zeros(1, 1)).isnan().all()  # padding


def test_smoothing_averages_the_steps_and_the_height_counts():
    prior = MotionPrior(sigma=0.5, smoothing=0.5, max_gap=5, batch_size=1)
    for cx in (0.30, 0.34, 0.36):  # velocity 0.5 * 0.04 = 0.02, then 0.5 * 0.02 + 0.5 * 0.02 = 0.02
        _refer(prior, _box(cx))
    assert prior.row_scores(_box(0.38)[None, None], torch.ones(1, 1)).item() == pytest.approx(1.0)
    taller = prior.row_scores(_box(0.38, h=0.6)[None, None], torch.ones(1, 1)).item()  # nearer the camera
    assert taller == pytest.approx(math.exp(-0.5 * (0.2 / 0.4 / 0.5) ** 2))


def test_the_width_grows_with_the_steps_without_a_referral():
    prior = MotionPrior(sigma=0.5, smoothing=1.0, max_gap=5, batch_size=1, sigma_growth=0.25)
    _refer(prior, _box(0.30))
    row, one = _box(0.30 + 0.5 * 0.4)[None, None], torch.ones(1, 1)  # one sigma (0.5 box heights) to the right
    assert prior.row_scores(row, one).item() == pytest.approx(math.exp(-0.5))  # the next step: sigma 0.5
    prior.update(torch.tensor([False]), torch.zeros(1, 4))
    assert prior.row_scores(row, one).item() == pytest.approx(math.exp(-0.5 * (0.5 / 0.75) ** 2))  # sigma 0.75
    _refer(prior, _box(0.30))  # a referral: back to sigma
    assert prior.row_scores(row, one).item() == pytest.approx(math.exp(-0.5))


def test_the_prediction_dies_after_max_gap_and_restarts_at_rest():
    prior = MotionPrior(sigma=0.5, smoothing=1.0, max_gap=2, batch_size=1)
    _refer(prior, _box(0.30))
    _refer(prior, _box(0.40))
    no = (torch.tensor([False]), torch.zeros(1, 4))
    prior.update(*no)  # the next step is the second after the referral: still live
    assert prior.row_scores(_box(0.60)[None, None], torch.ones(1, 1)).item() == pytest.approx(1.0)
    prior.update(*no)
    assert prior.row_scores(_box(0.70)[None, None], torch.ones(1, 1)).isnan().all()  # three steps: dropped
    _refer(prior, _box(0.10))  # a new model, at rest
    assert prior.row_scores(_box(0.10)[None, None], torch.ones(1, 1)).item() == pytest.approx(1.0)


def test_the_models_are_per_env():
    prior = MotionPrior(sigma=0.5, smoothing=1.0, max_gap=5, batch_size=2)
    prior.update(torch.tensor([True, True]), torch.stack([_box(0.3), _box(0.7)]))
    prior.update(torch.tensor([True, False]), torch.stack([_box(0.35), torch.zeros(4)]))
    rows = torch.stack([_box(0.40), _box(0.70)])[None].expand(2, 2, 4)  # (2, 2, 4)
    score = prior.row_scores(rows, torch.ones(2, 2))
    assert score[0].tolist() == pytest.approx([1.0, math.exp(-0.5 * (0.3 / 0.4 / 0.5) ** 2)])
    assert score[1].tolist() == pytest.approx([math.exp(-0.5 * (0.3 / 0.4 / 0.5) ** 2), 1.0])


def test_through_a_crossing_the_argmax_follows_the_referred_box():
    """Two look-alike boxes cross (one goes right, the other left, through the same place); rows are listed in x
    order, so the row index swaps. With equal refer logits the argmax of the scores keeps to the right-goer."""
    prior = MotionPrior(sigma=0.5, smoothing=1.0, max_gap=5, batch_size=1)
    valid = torch.ones(1, 2)
    followed = []
    for t in range(11):
        a, b = 0.2 + 0.06 * t, 0.8 - 0.06 * t  # a goes right, b left; they meet at t = 5
        rows = sorted([(a, "a"), (b, "b")])
        boxes = torch.stack([_box(x) for x, _ in rows])[None]  # (1, 2, 4)
        if t == 0:
            slot = [name for _, name in rows].index("a")  # the first referral is right
        else:
            slot = int(prior.row_scores(boxes, valid)[0].argmax())
        followed.append(rows[slot][1] if abs(a - b) > 1e-9 else "a")  # at the meeting point both rows are one box
        prior.update(torch.tensor([True]), boxes[0, slot][None])
    assert followed == ["a"] * 11


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 0.5, 5), "sigma"),
        ((float("nan"), 0.5, 5), "sigma"),
        ((0.5, 0.0, 5), "smoothing"),
        ((0.5, 1.5, 5), "smoothing"),
        ((0.5, 0.5, 0), "max_gap"),
        ((0.5, 0.5, 5, -0.1), "sigma_growth"),
    ],
)
def test_bad_prior_values_are_named(args, match):
    with pytest.raises(ValueError, match=match):
        MotionPrior(*args[:3], batch_size=1, sigma_growth=args[3] if len(args) > 3 else 0.0)


def test_a_batch_of_another_size_is_refused():
    prior = MotionPrior(0.5, 0.5, 5, batch_size=2)
    with pytest.raises(ValueError, match="holds 2 envs"):
        prior.row_scores(torch.zeros(1, 3, 4), torch.ones(1, 3))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (dict(refer_motion_weight=-1.0), "refer_motion_weight must be finite"),
        (dict(refer_motion_weight=float("inf")), "refer_motion_weight must be finite"),
        (dict(refer_motion_sigma=0.0), r"refer_motion_\* fields.*sigma must be"),
        (dict(refer_motion_center=1.5), "refer_motion_center must be a score"),
        (dict(refer_motion_sigma_growth=float("nan")), "sigma_growth must be"),
        (dict(refer_motion_smoothing=2.0), "smoothing must be in"),
        (dict(refer_motion_max_gap=0), "max_gap must be >= 1"),
        (dict(refer_motion_weight=3.0, use_refer_cot=False, use_tvbi=False), "needs use_refer_cot=True"),
    ],
)
def test_bad_config_values_are_named(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)


B, NUM_SLOTS, STEPS = 2, 4, 8


def test_the_policy_adds_the_motion_scores_to_the_refer_logits(monkeypatch):
    """Fixed refer logits favouring row 0 by 1 logit: the first step has no prediction (no scores, row 0); later the
    logits are raw + weight * (scores - centre) exactly and the referral is their argmax, which leaves row 0
    sometimes, for another row or for <NO_EXIST> (random boxes)."""
    weight, centre = 5.0, 0.5
    raw = torch.tensor([1.0, 0.0, 0.0, 0.0, -1.0]).expand(B, -1)  # (B, K+1): rows 0..3, <NO_EXIST>
    monkeypatch.setattr(RefertrackPolicy, "_refer_logits", lambda self, q, h, v: raw.clone())
    torch.manual_seed(0)
    motion = dict(refer_motion_weight=weight, refer_motion_center=centre, refer_motion_sigma=1.0)
    policy = RefertrackPolicy(tiny_config(num_slots=NUM_SLOTS, history_len=4, **motion)).eval()
    policy.reset()
    ep, moved = episode(0, STEPS, B, NUM_SLOTS, n_valid=NUM_SLOTS), 0
    for t in range(STEPS):
        every_row = {schema.CATALOG_VALID_KEY: torch.ones(B, NUM_SLOTS), schema.STATE_KEY: ep["state"][t]}
        policy.select_action(stream_obs(ep, t, every_row))
        out = policy.last_output
        score = out["motion_score"]  # (B, K)
        if t == 0:
            assert score.isnan().all() and out["slot"].tolist() == [0] * B
            continue
        expected = raw.clone()
        expected[:, :NUM_SLOTS] += torch.nan_to_num(weight * (score - centre), nan=0.0)
        assert torch.allclose(out["refer_logits"], expected)
        assert torch.equal(out["slot"], expected.argmax(-1))
        moved += int((out["slot"] != 0).sum())
    assert moved > 0
    policy.reset()
    assert policy.motion is None  # a new episode starts without a prediction
