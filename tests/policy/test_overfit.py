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
