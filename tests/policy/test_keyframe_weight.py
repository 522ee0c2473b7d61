"""keyframe_weight: the waypoint loss weighs the samples where holding the measured velocity misses the expert's
waypoints (braking, turning) above the cruise samples that copying already fits."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.planner import keyframe_weights, waypoint_targets

B, K, H, M = 2, 4, 4, 4
DT, STEPS = 0.1, (1, 2, 3, 4)


def _labels(commands: torch.Tensor) -> torch.Tensor:
    return waypoint_targets(commands, DT, STEPS)  # (B, M, 3)


def test_a_sample_that_copying_misses_weighs_more():
    vel = torch.tensor([[0.8, 0.0, 0.0], [0.8, 0.0, 0.0]])
    commands = torch.stack([vel[0].expand(4, 3), torch.zeros(4, 3)])  # row 0 cruises on, row 1 brakes to a stop
    valid = torch.ones(2, M, dtype=torch.bool)
    w = keyframe_weights(_labels(commands), vel, valid, DT, STEPS, gain=5.0)
    assert w[1] > w[0]
    torch.testing.assert_close(w.mean(), torch.tensor(1.0))
    missed = (0.8 * DT * torch.arange(1.0, 5.0)).pow(2).mean().sqrt()  # RMS of the held velocity's x after 1..4 steps
    torch.testing.assert_close(w[0] / w[1], 1.0 / (1.0 + 5.0 * missed))  # row 0: copying is exact, e = 0
    torch.testing.assert_close(keyframe_weights(_labels(commands), vel, valid, DT, STEPS, gain=0.0), torch.ones(2))


def test_rows_without_a_valid_waypoint_do_not_count_in_the_mean():
    vel = torch.zeros(3, 3)
    commands = torch.zeros(3, 4, 3)
    commands[1, :, 0] = 1.0
    valid = torch.tensor([[True] * M, [True] * M, [False] * M])  # row 2: a Refer-QA row or a padded one
    w = keyframe_weights(_labels(commands), vel, valid, DT, STEPS, gain=3.0)
    torch.testing.assert_close(w[:2].mean(), torch.tensor(1.0))


def _batch() -> dict:
    ep = episode(0, H, B, K, n_valid=3)
    ep["slots"][-1] = torch.tensor([0, 1])
    ep["valid"][-1, :, :2] = 1
    return window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS)


def _loss(policy: RefertrackPolicy, batch: dict) -> float:
    torch.manual_seed(1)
    with torch.no_grad():
        return policy.forward(batch)[1]["loss_waypoint"]


def test_the_loss_reads_the_measured_velocity_only_when_switched_on():
    batch = _batch()
    moved = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    moved[schema.STATE_KEY][0, -1, 0] += 2.0  # row 0 now moves fast: copying misses its labels more
    torch.manual_seed(0)
    on = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, keyframe_weight=5.0)).eval()
    off = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, keyframe_weight=0.0)).eval()
    off.load_state_dict(on.state_dict())
    assert _loss(on, batch) != pytest.approx(_loss(on, moved))
    assert _loss(off, batch) == pytest.approx(_loss(off, moved))
    assert _loss(on, batch) != pytest.approx(_loss(off, batch))
    no_state = {k: v for k, v in batch.items() if k != schema.STATE_KEY}
    with pytest.raises(ValueError, match="keyframe_weight=5.0 needs 'observation.state'"):
        on.forward(no_state)


def test_a_negative_weight_is_refused():
    with pytest.raises(ValueError, match="keyframe_weight must be >= 0"):
        tiny_config(keyframe_weight=-1.0)


def test_waypoint_axis_weights_scale_each_axis_of_the_loss():
    batch = _batch()
    losses = {}
    for weights in ((1.0, 1.0, 1.0), (2.0, 2.0, 2.0), (1.0, 1.0, 4.0), (1.0, 1.0, 7.0)):
        torch.manual_seed(0)
        policy = RefertrackPolicy(
            tiny_config(num_slots=K, history_len=H, num_waypoints=M, waypoint_axis_weights=weights)
        ).eval()
        losses[weights] = _loss(policy, batch)
    plain = losses[(1.0, 1.0, 1.0)]
    assert losses[(2.0, 2.0, 2.0)] == pytest.approx(2 * plain)
    theta = (losses[(1.0, 1.0, 4.0)] - plain) / 3  # the heading's share of the plain loss
    assert theta > 0 and losses[(1.0, 1.0, 7.0)] == pytest.approx(plain + 6 * theta)
    for bad in ((1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, float("nan"))):
        with pytest.raises(ValueError, match="waypoint_axis_weights must be 3 finite numbers > 0"):
            tiny_config(waypoint_axis_weights=bad)


def test_waypoint_step_weights_scale_each_waypoint_of_the_loss():
    batch = _batch()

    def loss(weights: tuple[float, ...] | None) -> float:
        torch.manual_seed(0)
        config = tiny_config(num_slots=K, history_len=H, num_waypoints=M, waypoint_step_weights=weights)
        return _loss(RefertrackPolicy(config).eval(), batch)

    plain = loss(None)
    assert loss((1.0,) * M) == pytest.approx(plain)
    assert loss((3.0,) * M) == pytest.approx(3 * plain)
    first = (loss((5.0, 1.0, 1.0, 1.0)) - plain) / 4  # the first waypoint's share of the plain loss
    assert 0 < first < plain and loss((9.0, 1.0, 1.0, 1.0)) == pytest.approx(plain + 8 * first)
    for bad in ((1.0,) * (M - 1), (1.0, 0.0, 1.0, 1.0), (1.0, 1.0, float("inf"), 1.0)):
        with pytest.raises(ValueError, match=f"waypoint_step_weights must be {M} finite numbers > 0"):
            tiny_config(num_waypoints=M, waypoint_step_weights=bad)
