"""Training stages, optimizer groups, and the sequence's invariance to instruction padding."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack.policy import RefertrackPolicy

K, H, M = 4, 3, 4


def test_stage1_trains_only_the_projector():
    policy = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, stage=1))
    trainable = {n for n, p in policy.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("vision.projector.") for n in trainable)
    groups = policy.get_optim_params()
    assert len(groups) == 1 and groups[0]["lr"] == policy.config.lr_new


def test_stage2_groups_have_their_learning_rates():
    cfg = tiny_config(num_slots=K, history_len=H, num_waypoints=M, lr_llm=1e-5, lr_new=2e-4, lr_head=3e-4)
    policy = RefertrackPolicy(cfg)
    groups = policy.get_optim_params()
    assert [g["lr"] for g in groups] == [1e-5, 3e-4, 2e-4]
    n_params = sum(p.numel() for g in groups for p in g["params"])
    assert n_params == sum(p.numel() for p in policy.parameters() if p.requires_grad)
    assert all(p.requires_grad for p in policy.vision.encoder.parameters())  # the tiny CNN trains


def test_instruction_left_padding_does_not_change_results():
    torch.manual_seed(0)
    short = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, max_instruction_tokens=16))
    long = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, max_instruction_tokens=40))
    long.load_state_dict(short.state_dict())
    ep = episode(2, H + 1, 2, K)
    batch = window_batch(ep, H, H, ep["slots"], M, INSTRUCTIONS)
    with torch.no_grad():
        a, b = short.eval().predict_window(batch), long.eval().predict_window(batch)
    assert long.layout.length == short.layout.length + 24
    torch.testing.assert_close(a["waypoints"], b["waypoints"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a["refer_logits"], b["refer_logits"], rtol=1e-4, atol=1e-4)


def test_the_tiny_preset_defaults_train_and_stream():
    """The preset as shipped (128 px, H=8, K=8, M=8, RoI + pointer + aux): one training step and one streaming step."""
    from lerobot_refertrack import schema
    from lerobot_refertrack.policy import RefertrackConfig

    cfg = RefertrackConfig(preset="tiny", device="cpu")
    assert (cfg.image_size, cfg.history_len, cfg.num_slots, cfg.num_waypoints) == (128, 8, 8, 8)
    assert (cfg.catalog_appearance, cfg.refer_readout, cfg.vision_backbone) == ("roi", "pointer", "cnn")
    assert cfg.state_input and cfg.answer_box
    torch.manual_seed(0)
    policy = RefertrackPolicy(cfg)
    ep = episode(0, cfg.history_len, 1, cfg.num_slots)
    ep["images"] = torch.rand(cfg.history_len, 1, 3, 128, 128)
    batch = window_batch(ep, cfg.history_len - 1, cfg.history_len, ep["slots"], cfg.num_waypoints, INSTRUCTIONS[:1])
    loss, logs = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and {"loss_waypoint", "loss_refer", "refer_acc"} <= set(logs)
    policy.eval().reset()
    act = policy.select_action(
        {
            schema.IMAGE_KEY: ep["images"][0],
            schema.CATALOG_BOXES_KEY: ep["boxes"][0],
            schema.CATALOG_VALID_KEY: ep["valid"][0],
            schema.STATE_KEY: ep["state"][0],
            schema.TASK_KEY: INSTRUCTIONS[:1],
        }
    )
    assert act.shape == (1, 3) and policy.last_output["waypoints"].shape == (1, 8, 3)
