"""Streaming inference == the batched training pass; the KV-cached pass 2 == a full recompute; frames encoded once."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

STEPS, B, K, H, M = 6, 2, 4, 4, 4


def _obs(ep, s):
    return {
        schema.IMAGE_KEY: ep["images"][s],
        schema.CATALOG_BOXES_KEY: ep["boxes"][s],
        schema.CATALOG_VALID_KEY: ep["valid"][s],
        schema.STATE_KEY: ep["state"][s],
        schema.TASK_KEY: INSTRUCTIONS,
    }


def _stream(policy, ep):
    policy.reset()
    slots, wps, acts = [], [], []
    for s in range(STEPS):
        acts.append(policy.select_action(_obs(ep, s)))
        slots.append(policy.last_output["slot"])
        wps.append(policy.last_output["waypoints"])
    return torch.stack(slots), torch.stack(wps), torch.stack(acts)


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    p = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M))
    return p.eval()


@pytest.mark.parametrize(
    "readout,ours,cue",
    [("token", False, False), ("pointer", False, False), ("pointer", True, False), ("token", False, True)],
)
def test_streaming_equals_batched_forward(readout, ours, cue):
    """ours: with the tiny preset's state_input and answer_box on; cue: with the track cue (off its zero start)."""
    torch.manual_seed(1)
    cfg = tiny_config(
        num_slots=K,
        history_len=H,
        num_waypoints=M,
        refer_readout=readout,
        state_input=ours,
        answer_box=ours,
        track_cue=cue,
    )
    p = RefertrackPolicy(cfg).eval()
    with torch.no_grad():  # spread the slot-token rows so an untrained model's choices vary across steps
        p.llm.get_output_embeddings().weight[p.slot_vocab_ids] = 3 * torch.randn(K + 1, p.d_model)
        if cue:
            torch.nn.init.normal_(p.track_cue.mlp[2].weight, std=1.0)
    ep = episode(3, STEPS, B, K, n_valid=3)
    slots, wps, _ = _stream(p, ep)
    assert len(set(slots.flatten().tolist())) > 1  # the choices vary, so the FIFO boxes matter
    with torch.no_grad():
        for s in range(STEPS):  # includes the padded episode start (s < H-1) and full windows
            out = p.predict_window(window_batch(ep, s, H, slots, M, INSTRUCTIONS))
            assert torch.equal(out["refer_logits"].argmax(-1), slots[s])
            torch.testing.assert_close(out["waypoints"], wps[s], rtol=1e-4, atol=1e-5)


def test_history_boxes_matter_for_the_batched_pass(policy):
    """Guards the test above: a wrong FIFO (other slots) changes the waypoints."""
    ep = episode(3, STEPS, B, K, n_valid=3)
    slots, wps, _ = _stream(policy, ep)
    wrong = (slots + 1) % 3
    with torch.no_grad():
        out = policy.predict_window(
            window_batch(ep, STEPS - 1, H, torch.cat([wrong[:-1], slots[-1:]]), M, INSTRUCTIONS)
        )
    assert not torch.allclose(out["waypoints"], wps[-1], atol=1e-5)


def test_kv_cache_equals_full_recompute(policy):
    ep = episode(4, STEPS, B, K)
    slots_kv, wps_kv, acts_kv = _stream(policy, ep)
    policy.config.use_kv_cache = False
    try:
        slots_full, wps_full, acts_full = _stream(policy, ep)
    finally:
        policy.config.use_kv_cache = True
    assert torch.equal(slots_kv, slots_full)
    torch.testing.assert_close(wps_kv, wps_full, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(acts_kv, acts_full, rtol=1e-4, atol=1e-4)


def test_history_reuse_equals_recompute_and_encodes_each_frame_once(policy):
    ep = episode(5, STEPS, B, K)
    calls = []
    hook = policy.vision.encoder.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    try:
        slots, wps, _ = _stream(policy, ep)
        assert calls == [B] * STEPS  # one encoder call per step, on this step's B frames only
        calls.clear()
        recompute = RefertrackPolicy(policy.config.__class__(**{**policy.config.__dict__, "recompute_history": True}))
        recompute.load_state_dict(policy.state_dict())
        recompute.eval()
        hook2 = recompute.vision.encoder.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
        slots_r, wps_r, _ = _stream(recompute, ep)
        hook2.remove()
    finally:
        hook.remove()
    assert calls == [B, B * (H - 1)] * STEPS  # the naive baseline re-encodes the H-1 history frames
    assert torch.equal(slots, slots_r)
    torch.testing.assert_close(wps, wps_r, rtol=1e-4, atol=1e-5)


def test_reset_restarts_the_episode(policy):
    ep = episode(6, STEPS, B, K)
    _, wps_a, _ = _stream(policy, ep)
    _, wps_b, _ = _stream(policy, ep)  # _stream calls reset(): identical
    assert torch.equal(wps_a, wps_b)
    policy.select_action(_obs(ep, 0))
    with pytest.raises(ValueError, match="batch size changed"):
        policy.select_action({k: (v[:1] if torch.is_tensor(v) else v[:1]) for k, v in _obs(ep, 1).items()})
    policy.reset()


def test_action_chunk_starts_with_the_selected_action(policy):
    ep = episode(7, 3, B, K)
    policy.reset()
    acts = [policy.select_action(_obs(ep, s)) for s in range(3)]
    policy.reset()
    chunks = [policy.predict_action_chunk(_obs(ep, s)) for s in range(3)]
    assert chunks[0].shape == (B, M, 3)
    for a, c in zip(acts, chunks):
        torch.testing.assert_close(c[:, 0], a, rtol=1e-5, atol=1e-6)
    policy.reset()
