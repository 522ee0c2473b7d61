"""A short overfit: the loss drops on a tiny fixed batch, every term included (nav, Refer-QA, aux attributes)."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

K, H, M, B = 4, 3, 4, 4


def test_loss_drops_on_a_fixed_batch():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, wrong_target_rate=0.2))
    ep = episode(0, H + 2, B, K)
    batch = window_batch(ep, H + 1, H, ep["slots"], M, INSTRUCTIONS * 2)
    batch[schema.SAMPLE_IS_QA_KEY] = torch.tensor([0.0, 0.0, 0.0, 1.0]).view(B, 1, 1).expand(B, H, 1)
    batch[schema.TARGET_ATTRS_KEY] = torch.randint(0, 3, (B, H, len(schema.ATTRIBUTES)))
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    first = None
    for _ in range(40):
        loss, logs = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first or logs
    assert {"loss_waypoint", "loss_refer", "loss_text", "loss_attr", "refer_acc"} <= set(logs)
    assert logs["loss"] < 0.5 * first["loss"], (first, logs)
    assert logs["loss_text"] < 0.7 * first["loss_text"] and logs["loss_attr"] < first["loss_attr"]
    assert logs["refer_acc"] == 1.0


def test_wrong_target_injection_replaces_with_another_person_or_zeros():
    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, wrong_target_rate=1.0))
    cat = torch.tensor([[0.0, 0.0, 0.2, 0.4], [0.5, 0.1, 0.7, 0.6], [0.3, 0.3, 0.4, 0.9], [0.0, 0.0, 0.0, 0.0]])
    cat = cat.expand(64, 2, K, 4)
    valid = torch.tensor([1.0, 1.0, 1.0, 0.0]).expand(64, 2, K)
    target = cat[:, :, 0].clone()  # the target is row 0
    target[:, 1] = 0.0  # not seen in the second history frame: never injected
    out = policy._inject_wrong_targets(target, cat, valid)
    seen = out[:, 0]
    is_zero = seen.abs().sum(-1) == 0
    is_other = (seen.unsqueeze(1) == cat[:, 0, 1:3]).all(-1).any(-1)
    assert (is_zero | is_other).all() and is_zero.any() and is_other.any()
    assert torch.equal(out[:, 1], torch.zeros(64, 4))
    policy.config.wrong_target_rate = 0.0
    assert torch.equal(policy._inject_wrong_targets(target, cat, valid), target)
