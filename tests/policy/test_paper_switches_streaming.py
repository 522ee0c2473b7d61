"""The paper preset's reference switches at tiny size: training runs, streaming == the batched pass, KV == full."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

STEPS, B, K, H, M = 6, 2, 4, 4, 8
REFERENCE = dict(
    token_vocabulary="reference",
    indicator_mlp_norm=True,
    catalog_null_box=True,
    position_ids="sequential",
    time_index="raw",
    history_box_padding="earliest",
    frame_padding="center",
    resize_mode="bicubic",
    waypoint_steps=(0, 1, 2, 3, 5, 6, 7, 8),
    waypoint_scale=(0.8, 0.8, 1.572),
    catalog_appearance="none",
    refer_readout="token",
    aux_attribute_loss_weight=0.0,
)


def _policy(seed: int) -> RefertrackPolicy:
    torch.manual_seed(seed)
    p = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **REFERENCE))
    with torch.no_grad():  # spread the slot-token rows so an untrained model's choices vary across steps
        p.llm.get_output_embeddings().weight[p.slot_vocab_ids] = 3 * torch.randn(K + 1, p.d_model)
        p.null_bbox_emb.normal_()
    return p


def _stream(policy, ep):
    policy.reset()
    slots, wps, acts = [], [], []
    for s in range(STEPS):
        obs = {
            schema.IMAGE_KEY: ep["images"][s],
            schema.CATALOG_BOXES_KEY: ep["boxes"][s],
            schema.CATALOG_VALID_KEY: ep["valid"][s],
            schema.TASK_KEY: INSTRUCTIONS,
        }
        acts.append(policy.select_action(obs))
        slots.append(policy.last_output["slot"])
        wps.append(policy.last_output["waypoints"])
    return torch.stack(slots), torch.stack(wps), torch.stack(acts)


def test_training_step_with_the_reference_switches():
    p = _policy(0).train()
    ep = episode(0, H, B, K)
    batch = window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS)
    loss, logs = p.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and logs["loss_waypoint"] > 0
    assert p.act_token.grad is not None and p.act_token.grad.abs().sum() > 0  # the act parameter learns
    assert p.tvi.time_mlp[1].weight.grad is not None  # the LayerNorm inside the TVI MLP


def test_streaming_equals_batched_forward_with_the_reference_switches():
    p = _policy(1).eval()
    ep = episode(3, STEPS, B, K, n_valid=3)
    slots, wps, acts = _stream(p, ep)
    assert len(set(slots.flatten().tolist())) > 1  # the choices vary, so the FIFO boxes and their padding matter
    with torch.no_grad():
        for s in range(STEPS):  # the padded start (earliest-box padding) and full windows
            out = p.predict_window(window_batch(ep, s, H, slots, M, INSTRUCTIONS))
            assert torch.equal(out["refer_logits"].argmax(-1), slots[s])
            torch.testing.assert_close(out["waypoints"], wps[s], rtol=1e-4, atol=1e-5)
    stop = slots == K
    torch.testing.assert_close(acts[~stop], (wps[:, :, 1] / 0.1)[~stop])  # the command sent is waypoint 1 / dt
    assert (acts[stop] == 0).all()


def test_kv_cache_equals_full_recompute_with_sequential_positions():
    p = _policy(2).eval()
    ep = episode(4, STEPS, B, K)
    slots_kv, wps_kv, _ = _stream(p, ep)
    p.config.use_kv_cache = False
    slots_full, wps_full, _ = _stream(p, ep)
    assert torch.equal(slots_kv, slots_full)
    torch.testing.assert_close(wps_kv, wps_full, rtol=1e-4, atol=1e-5)
