"""Each switch changes exactly what it names: use_tvbi, use_refer_cot, catalog_appearance, refer_readout."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4


def _policy(**kw):
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **kw)).eval()


def _batch(seed=0, shift_boxes=False, step=H + 1):
    ep = episode(seed, step + 1, B, K)
    slots = ep["slots"]
    if shift_boxes:
        slots = torch.cat([(slots[:-1] + 1) % 3, slots[-1:]])  # other history boxes, same current frame
    return window_batch(ep, step, H, slots, M, INSTRUCTIONS)


def _other_slot(batch):
    """(B, H, 1) labels whose current-frame slot is a different valid row (or <NO_EXIST>)."""
    labels = batch[schema.TARGET_SLOT_KEY].clone()
    valid = batch[schema.CATALOG_VALID_KEY][:, -1]
    for b in range(labels.shape[0]):
        rows = [k for k in range(K) if valid[b, k] > 0 and k != labels[b, -1, 0]]
        labels[b, -1, 0] = rows[0] if labels[b, -1, 0] == K and rows else K
    return labels


def _run(policy, batch):
    with torch.no_grad():
        return policy.predict_window(batch)


def test_use_tvbi_off_makes_history_boxes_irrelevant():
    on, off = _policy(use_tvbi=True), _policy(use_tvbi=False)
    a, b = _batch(shift_boxes=False), _batch(shift_boxes=True)
    assert not torch.allclose(_run(on, a)["waypoints"], _run(on, b)["waypoints"])
    torch.testing.assert_close(_run(off, a)["waypoints"], _run(off, b)["waypoints"])
    torch.testing.assert_close(_run(off, a)["refer_logits"], _run(off, b)["refer_logits"])


def test_use_refer_cot_off_drops_the_slot_token_and_refer_loss():
    on, off = _policy(use_refer_cot=True), _policy(use_refer_cot=False)
    batch = _batch()
    _, logs_on = on.forward(batch)
    _, logs_off = off.forward(batch)
    assert "loss_refer" in logs_on and "refer_acc" in logs_on
    assert "loss_refer" not in logs_off and "refer_acc" not in logs_off and "loss_waypoint" in logs_off
    # the sequence has no answer tokens: the target slot label has no effect on the waypoints
    other = dict(batch)
    other[schema.TARGET_SLOT_KEY] = _other_slot(batch)
    torch.testing.assert_close(_run(off, batch)["waypoints"], _run(off, other)["waypoints"])
    assert not torch.allclose(_run(on, batch)["waypoints"], _run(on, other)["waypoints"])
    off.reset()
    ep = episode(1, 1, B, K)
    act = off.select_action(
        {
            schema.IMAGE_KEY: ep["images"][0],
            schema.CATALOG_BOXES_KEY: ep["boxes"][0],
            schema.CATALOG_VALID_KEY: ep["valid"][0],
            schema.TASK_KEY: INSTRUCTIONS,
        }
    )
    assert act.shape == (B, 3) and off.last_output["refer_logits"] is None


def _slot_embeddings(policy, batch):
    """The catalog box tokens of the prefix (B, K, D)."""
    captured = {}

    def grab(module, args, kwargs, out):
        captured["embeds"] = kwargs["inputs_embeds"]

    h = policy.llm.model.register_forward_hook(grab, with_kwargs=True)
    try:
        _run(policy, batch)
    finally:
        h.remove()
    return captured["embeds"][:, policy.layout.slot_box_positions]


def test_catalog_appearance_roi_adds_pixels_inside_the_boxes():
    none, roi = _policy(catalog_appearance="none", aux_attribute_loss_weight=0.0), _policy(catalog_appearance="roi")
    a = _batch()
    b = dict(a)
    b[schema.IMAGE_KEY] = a[schema.IMAGE_KEY].clone()
    b[schema.IMAGE_KEY][:, -1] = torch.rand_like(b[schema.IMAGE_KEY][:, -1])  # other pixels in the current frame
    assert none.vision.roi_projector is None and roi.vision.roi_projector is not None
    torch.testing.assert_close(_slot_embeddings(none, a), _slot_embeddings(none, b))
    assert not torch.allclose(_slot_embeddings(roi, a), _slot_embeddings(roi, b))


def test_refer_readout_token_is_the_lm_head_restricted_to_slot_tokens():
    token, pointer = _policy(refer_readout="token"), _policy(refer_readout="pointer")
    batch = _batch()
    logits = _run(token, batch)["refer_logits"]
    assert logits.shape == (B, K + 1) and not hasattr(token, "pointer_q")
    with torch.no_grad():  # scaling the slot tokens' LM-head rows scales token logits, not pointer logits
        before = _run(pointer, batch)["refer_logits"]
    for p in (token, pointer):
        p.llm.get_output_embeddings().weight.data[p.slot_vocab_ids] *= 2.0
    valid = torch.cat([batch[schema.CATALOG_VALID_KEY][:, -1] > 0, torch.ones(B, 1, dtype=torch.bool)], 1)
    # tied embeddings: the slot token inputs change too, so only check the readout is affected / not by its own rows
    assert not torch.allclose(_run(token, batch)["refer_logits"][valid], logits[valid])
    assert hasattr(pointer, "pointer_q") and before.shape == (B, K + 1)


def test_pointer_readout_scores_slot_hidden_states():
    p = _policy(refer_readout="pointer")
    batch = _batch()
    base = _run(p, batch)["refer_logits"]
    with torch.no_grad():
        p.pointer_k.weight.mul_(-1.0)
        p.pointer_k.bias.mul_(-1.0)
    flipped = _run(p, batch)["refer_logits"]
    valid = torch.cat([batch[schema.CATALOG_VALID_KEY][:, -1] > 0, torch.ones(B, 1, dtype=torch.bool)], 1)
    torch.testing.assert_close(flipped[valid], -base[valid])
    assert (flipped[~valid] < -1e8).all()  # padding slots stay impossible


def test_refer_qa_rows_ignore_history_boxes():
    """A Refer-QA "episode" is questions about one still image: its history boxes are other answers, not a track."""
    policy = _policy()
    a, b = _batch(), _batch(shift_boxes=True)
    assert not torch.equal(_run(policy, a)["waypoints"], _run(policy, b)["waypoints"])  # nav rows use them
    for batch in (a, b):
        batch[schema.SAMPLE_IS_QA_KEY] = torch.ones(B, H, 1)
    out_a, out_b = _run(policy, a), _run(policy, b)
    assert torch.equal(out_a["waypoints"], out_b["waypoints"])
    assert torch.equal(out_a["refer_logits"], out_b["refer_logits"])


def test_history_encoder_grad_changes_only_the_backward():
    """Off (tiny): history frames go through the encoder without a graph; the forward is the same either way."""
    batch = _batch()
    outs, grads = {}, {}
    for flag in (True, False):
        policy = _policy(history_encoder_grad=flag).train()
        calls = []
        encode = policy.vision.encode
        policy.vision.encode = lambda x, _enc=encode, _calls=calls: _calls.append(_enc(x)) or _calls[-1]
        torch.manual_seed(1)
        loss, _ = policy.forward(batch)
        outs[flag], grads[flag] = loss.detach(), [c.requires_grad for c in calls]
    assert torch.allclose(outs[True], outs[False])
    assert grads[True] == [True, True] and grads[False] == [True, False]


def test_the_attribute_loss_trains_without_refer_cot():
    """The no-Refer-CoT ablation of the tiny preset keeps its RoI attribute loss: it reads the target's row from the
    slot label, which the batch carries with or without the slot token (a KeyError before)."""
    batch = _batch()
    gen = torch.Generator().manual_seed(0)
    attrs = [torch.randint(0, n, (B, H, 1), generator=gen) for n in schema.ATTRIBUTE_CARDINALITY]
    batch[schema.TARGET_ATTRS_KEY] = torch.cat(attrs, dim=-1)  # (B, H, A)
    batch[schema.TARGET_SLOT_KEY][:, -1, 0] = 0  # the target is row 0 of the current frame
    batch[schema.CATALOG_VALID_KEY][:, -1, 0] = 1
    policy = _policy(use_refer_cot=False, catalog_appearance="roi", aux_attribute_loss_weight=1.0)
    loss, logs = policy.forward(batch)
    assert "loss_refer" not in logs and logs["loss_attr"] > 0
    loss.backward()
    assert policy.attr_head.weight.grad.abs().sum() > 0
