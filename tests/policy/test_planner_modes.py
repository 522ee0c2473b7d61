"""planner_modes: K plans and a score per plan, fitted by relaxed winner-take-all; the command from the best-scored
plan. One observation with two labels (turn left, turn right) is where one MSE plan fits their mean."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, stream_obs, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.planner import pick_plan, winner_take_all

K, H, M, B = 4, 3, 4, 4


def test_the_nearest_plan_wins_and_the_others_share_eps():
    errors = torch.tensor([[3.0, 1.0, 2.0], [0.5, 4.0, 9.0]])
    w, winner = winner_take_all(errors, eps=0.1)
    assert winner.tolist() == [1, 0]
    torch.testing.assert_close(w, torch.tensor([[0.05, 0.9, 0.05], [0.9, 0.05, 0.05]]))
    w0, _ = winner_take_all(errors, eps=0.0)
    torch.testing.assert_close(w0, torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))
    one, _ = winner_take_all(errors[:, :1], eps=0.1)
    torch.testing.assert_close(one, torch.ones(2, 1))  # one plan: the plain loss


def test_the_best_scored_plan_is_picked():
    plans = torch.arange(2 * 3 * M * 3, dtype=torch.float32).view(2, 3, M, 3)
    scores = torch.tensor([[0.0, 2.0, 1.0], [5.0, -1.0, 0.0]])
    picked = pick_plan(plans, scores.argmax(-1))
    assert torch.equal(picked[0], plans[0, 1]) and torch.equal(picked[1], plans[1, 0])


def _two_label_batch() -> dict:
    """B rows of one and the same observation; rows 0, 1 labelled with a left turn, rows 2, 3 with a right turn."""
    ep = episode(0, H + 2, 1, K)
    ep = {name: v.expand(v.shape[0], B, *v.shape[2:]).clone() for name, v in ep.items()}
    batch = window_batch(ep, H + 1, H, ep["slots"], M, INSTRUCTIONS[:1] * B)
    turn = torch.tensor([1.0, 1.0, -1.0, -1.0])  # rad/s
    batch[schema.ACTION_KEY] = torch.stack([torch.full((B,), 0.5), torch.zeros(B), turn], -1)[:, None].repeat(1, M, 1)
    return batch


def _fit(modes: int) -> tuple[RefertrackPolicy, dict]:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, planner_modes=modes))
    batch = _two_label_batch()
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    for _ in range(60):
        loss, logs = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return policy.eval(), batch


def test_two_plans_fit_two_labels_of_one_observation_where_one_plan_fits_their_mean():
    one, batch = _fit(1)
    two, _ = _fit(2)
    with torch.no_grad():
        single = one.predict_window(batch)["plans"][0, :, -1, 2]  # (1,) the last waypoint's heading
        out = two.predict_window(batch)
        logs = two.forward(batch)[1]
    headings = out["plans"][0, :, -1, 2]  # (2,) rad: one plan turns left, the other right
    assert single.abs().max() < 0.1  # the mean of +0.4 and -0.4 rad
    assert headings.max() > 0.25 and headings.min() < -0.25
    assert logs["loss_waypoint"] < 0.2 * one.forward(batch)[1]["loss_waypoint"]
    assert "loss_plan_score" in logs and "loss_plan_score" not in one.forward(batch)[1]
    best = out["plan_scores"].argmax(-1)  # (B,)
    assert torch.equal(out["waypoints"], out["plans"][torch.arange(B), best])


def _streamed(policy: RefertrackPolicy, ep: dict) -> torch.Tensor:
    policy.reset()
    with torch.no_grad():
        policy.select_action(stream_obs(ep, 0))
    return policy.last_output["waypoints"]  # (B, M, 3)


def test_streaming_sends_the_best_scored_plan():
    torch.manual_seed(0)
    multi = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, planner_modes=3)).eval()
    single = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M)).eval()
    single.load_state_dict(multi.state_dict(), strict=False)
    ep = episode(3, 2, 2, K)
    with torch.no_grad():
        multi.planner_score[1].weight.zero_()
        multi.planner_score[1].bias.copy_(torch.tensor([5.0, 0.0, 0.0]))  # plan 0 always best
    first = _streamed(multi, ep)
    torch.testing.assert_close(first, _streamed(single, ep))  # plan 0 is the one-plan head's
    with torch.no_grad():
        multi.planner_score[1].bias.copy_(torch.tensor([0.0, 0.0, 5.0]))  # plan 2 always best
    sent = _streamed(multi, ep)
    assert not torch.allclose(sent, first)
    assert multi.last_output["plans"].shape == (2, 3, M, 3) and multi.last_output["plan_scores"].shape == (2, 3)
    assert torch.equal(sent, multi.last_output["plans"][:, 2])
    assert multi.last_output["plan_sent"].tolist() == [2, 2]
    assert "plans" not in single.last_output  # one plan: nothing more to show
    multi.config.planner_send = 1  # the probe: plan 1 whatever the scores
    assert torch.equal(_streamed(multi, ep), multi.last_output["plans"][:, 1])
    assert multi.last_output["plan_sent"].tolist() == [1, 1]


def test_a_one_plan_checkpoint_loads_into_plan_zero():
    torch.manual_seed(0)
    single = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M))
    multi = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, planner_modes=3))
    missing, unexpected = multi.load_state_dict(single.state_dict(), strict=False)
    assert not unexpected and missing and all(n.startswith(("planner_alt.", "planner_score.")) for n in missing)
    h = torch.randn(2, single.d_model)
    with torch.no_grad():
        torch.testing.assert_close(multi._plans(h, None, None)[0][:, 0], single._plans(h, None, None)[0][:, 0])
    assert not hasattr(single, "planner_alt")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("planner_modes", 0, "planner_modes must be an integer >= 1"),
        ("planner_modes", 2.5, "planner_modes must be an integer >= 1"),
        ("planner_mode_eps", 1.0, r"planner_mode_eps must be in \[0, 1\)"),
        ("planner_mode_loss_weight", -1.0, "planner_mode_loss_weight must be >= 0"),
        ("planner_send", 1, "planner_send=1 needs planner_modes > it, got 1"),
        ("planner_send", -2, "planner_send must be -1"),
    ],
)
def test_bad_values_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**{field: value})


def test_the_plan_sent_is_an_evaluation_switch():
    from lerobot_refertrack.bench.eval import split_switches

    assert split_switches("m=ckpt@planner_send=0") == ("m=ckpt", {"planner_send": 0})
