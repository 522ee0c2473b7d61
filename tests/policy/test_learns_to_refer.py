"""Slow: the tiny preset (CNN + RoI + pointer + aux) learns to refer on the bench's coloured-people probe task."""

import pytest
import torch

from lerobot_refertrack.bench.policy import BenchConfig, ProbeConfig, _make_policy, _probe_batch


@pytest.mark.slow
def test_tiny_preset_learns_to_refer():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    pc = ProbeConfig()
    policy = _make_policy(BenchConfig(), 2, image_size=pc.image_size, num_slots=pc.num_slots, wrong_target_rate=0.0)
    opt = torch.optim.AdamW([{**g, "lr": pc.lr} for g in policy.get_optim_params()])
    gen = torch.Generator().manual_seed(1)
    held_out = _probe_batch(pc, torch.Generator().manual_seed(123), 256)
    policy.train()
    for _ in range(150):
        loss, _ = policy.forward(_probe_batch(pc, gen, pc.batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    with torch.no_grad():
        out = policy.predict_window(held_out)
    acc = (out["refer_logits"].argmax(-1) == out["slot_label"]).float().mean().item()
    chance = 1.0 / 3.0  # about 1-5 people + <NO_EXIST>
    assert acc > 0.85, f"held-out refer accuracy {acc:.3f} (chance ~{chance:.2f})"
