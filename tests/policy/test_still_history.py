"""A Refer-QA row's history is its current frame's coarse tokens: its history frames are never encoded, and the
result equals encoding a still image's window frame by frame."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

K, H, M, B = 4, 4, 4, 4
QA_ROW = 3


def _batch(qa: bool) -> dict:
    ep = episode(0, H + 2, B, K)
    batch = window_batch(ep, H + 1, H, ep["slots"], M, INSTRUCTIONS * 2)
    is_qa = torch.zeros(B, H, 1)
    is_qa[QA_ROW] = float(qa)
    batch[schema.SAMPLE_IS_QA_KEY] = is_qa
    return batch


def _policy() -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M)).eval()


def _run(policy: RefertrackPolicy, batch: dict) -> tuple[dict, int]:
    """predict_window's output and the number of frames the vision encoder saw."""
    seen = []
    hook = policy.vision.encoder.register_forward_hook(lambda _m, args, _out: seen.append(args[0].shape[0]))
    try:
        with torch.no_grad():
            out = policy.predict_window(batch)
    finally:
        hook.remove()
    return out, sum(seen)


def test_qa_history_frames_are_not_encoded_and_do_not_matter():
    policy = _policy()
    batch = _batch(qa=True)
    out, frames = _run(policy, batch)
    assert frames == B + (B - 1) * (H - 1)  # every current frame, the history of the nav rows only

    changed = dict(batch)
    images = batch[schema.IMAGE_KEY].clone()
    images[QA_ROW, :-1] = torch.rand_like(images[QA_ROW, :-1])  # the QA row's history frames
    images[0, :-1] = torch.rand_like(images[0, :-1])  # a nav row's history frames
    changed[schema.IMAGE_KEY] = images
    out2, _ = _run(policy, changed)
    assert torch.equal(out2["waypoints"][QA_ROW], out["waypoints"][QA_ROW])
    assert torch.equal(out2["refer_logits"][QA_ROW], out["refer_logits"][QA_ROW])
    assert not torch.allclose(out2["waypoints"][0], out["waypoints"][0])


def test_qa_row_equals_a_still_window_encoded_frame_by_frame():
    policy = _policy()
    qa = _batch(qa=True)
    still = _batch(qa=False)  # the same row as a nav row whose window repeats its current frame, nothing seen
    images = still[schema.IMAGE_KEY].clone()
    images[QA_ROW] = images[QA_ROW, -1:].expand(H, -1, -1, -1)
    still[schema.IMAGE_KEY] = images
    boxes = still[schema.TARGET_BOX_KEY].clone()
    boxes[QA_ROW] = 0.0
    still[schema.TARGET_BOX_KEY] = boxes
    qa[schema.IMAGE_KEY] = images
    out_qa, _ = _run(policy, qa)
    out_still, frames = _run(policy, still)
    assert frames == B * H
    torch.testing.assert_close(out_qa["waypoints"][QA_ROW], out_still["waypoints"][QA_ROW], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out_qa["refer_logits"][QA_ROW], out_still["refer_logits"][QA_ROW], rtol=1e-4, atol=1e-5)
