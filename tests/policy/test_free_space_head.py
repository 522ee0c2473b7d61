"""The free-space auxiliary head (aux_free_space_loss_weight) and its planner input (free_space_to_planner): the loss
reads only known nav columns, the head learns its label, the planner reads the detached prediction, and bad input
or config values are refused by name."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M, F = 2, 4, 4, 4, schema.FREE_SPACE_COLUMNS


def _policy(**switches) -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **switches))


def _batch(label: torch.Tensor | None = None) -> dict:
    ep = episode(0, H, B, K, n_valid=3)
    batch = window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS)
    if label is None:  # a wall near on the left, open on the right: (B, F) metres
        label = torch.linspace(0.5, 4.0, F).expand(B, F)
    batch[schema.FREE_SPACE_KEY] = label.unsqueeze(1).expand(B, H, -1).clone()  # (B, H, F), windowed like labels
    return batch


def test_the_loss_counts_known_nav_columns_only():
    policy = _policy(aux_free_space_loss_weight=1.0).train()
    _, logs = policy.forward(_batch())
    assert logs["loss_free_space"] > 0
    _, unknown = policy.forward(_batch(torch.full((B, F), -1.0)))  # Refer-QA rows' label: nothing to learn
    assert unknown["loss_free_space"] == 0.0
    qa = _batch()
    qa[schema.SAMPLE_IS_QA_KEY] = torch.ones(B, H, 1)
    _, as_qa = policy.forward(qa)
    assert as_qa["loss_free_space"] == 0.0
    assert "loss_free_space" not in _policy().train().forward(_batch())[1]  # off by default: no head, no term


def test_the_head_learns_its_label_and_shapes_the_encoder():
    policy = _policy(aux_free_space_loss_weight=1.0, waypoint_loss_weight=0.0, refer_loss_weight=0.0).train()
    batch = _batch()
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        loss, logs = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        first = logs["loss_free_space"] if first is None else first
        assert policy.vision.encoder.net[0].weight.grad.abs().sum() > 0  # the CNN learns from the label too
        opt.step()
    assert logs["loss_free_space"] < 0.2 * first
    with torch.no_grad():
        pred = policy.predict_window(batch)["free_space"] * policy.config.free_space_range_m  # (B, F) metres
    assert pred.shape == (B, F) and pred[:, 0].mean() < pred[:, -1].mean()  # left near, right far


def test_the_planner_reads_the_prediction_detached():
    policy = _policy(aux_free_space_loss_weight=1.0, free_space_to_planner=True).train()
    batch = _batch()
    out = policy.predict_window(batch)
    h = torch.randn(B, policy.d_model)
    free = out["free_space"]
    assert not torch.allclose(
        policy._plans(h, None, free)[0][:, 0], policy._plans(h, None, torch.zeros_like(free))[0][:, 0]
    )
    out["waypoints"].sum().backward()  # the waypoints' gradient stops at the prediction
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in policy.free_space_head.parameters())
    assert policy.act_free[0].weight.grad.abs().sum() > 0
    off = _policy(aux_free_space_loss_weight=1.0).eval()
    torch.testing.assert_close(off._plans(h, None, free)[0][:, 0], off._plans(h, None, torch.zeros_like(free))[0][:, 0])


def test_streaming_reports_the_prediction_in_metres():
    policy = _policy(aux_free_space_loss_weight=1.0, free_space_to_planner=True, fallback_stop=False).eval()
    ep = episode(1, 2, B, K, n_valid=3)
    obs = {
        schema.IMAGE_KEY: ep["images"][0],
        schema.CATALOG_BOXES_KEY: ep["boxes"][0],
        schema.CATALOG_VALID_KEY: ep["valid"][0],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    policy.reset()
    with torch.no_grad():
        action = policy.select_action(obs)
    free = policy.last_output["free_space_m"]
    assert action.shape == (B, 3) and free.shape == (B, F)
    assert ((free >= 0) & (free <= policy.config.free_space_range_m)).all()


def test_bad_input_and_config_values_are_named():
    policy = _policy(aux_free_space_loss_weight=1.0).train()
    batch = _batch()
    del batch[schema.FREE_SPACE_KEY]
    with pytest.raises(ValueError, match="needs 'observation.free_space'"):
        policy.forward(batch)
    with pytest.raises(ValueError, match="has 8 columns, expected free_space_columns=16"):
        policy.forward(_batch(torch.ones(B, 8)))
    with pytest.raises(ValueError, match="free_space_to_planner=true needs aux_free_space_loss_weight > 0"):
        tiny_config(free_space_to_planner=True)
    with pytest.raises(ValueError, match="aux_free_space_loss_weight must be >= 0"):
        tiny_config(aux_free_space_loss_weight=-1.0)
    with pytest.raises(ValueError, match="free_space_range_m must be > 0"):
        tiny_config(aux_free_space_loss_weight=1.0, free_space_range_m=0.0)
