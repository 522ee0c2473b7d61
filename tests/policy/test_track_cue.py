"""track_cue: each catalog row's match with the latest seen TVBI history box, added to its box token. The features
are the documented ones, the cue starts at zero (a checkpoint without it loads and answers as before), it learns,
it changes the referral once trained, it saves and reloads, and it needs TVBI."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.track_cue import latest_seen, track_cue_features

B, K, H, M = 3, 4, 4, 4


def test_the_latest_seen_box_and_its_age():
    hist = torch.zeros(3, 3, 4)  # (B, T, 4) oldest first
    hist[0, 0] = torch.tensor([0.1, 0.1, 0.2, 0.5])
    hist[0, 1] = torch.tensor([0.3, 0.1, 0.4, 0.5])  # row 0: last seen two frames before the current one
    hist[1, 2] = torch.tensor([0.5, 0.2, 0.6, 0.6])  # row 1: the previous frame
    box, seen, age = latest_seen(hist)
    torch.testing.assert_close(box[0], hist[0, 1])
    torch.testing.assert_close(box[1], hist[1, 2])
    assert seen.tolist() == [True, True, False] and age.tolist() == [2.0, 1.0, 0.0]
    assert (box[2] == 0).all()


def test_the_features_match_each_row_with_that_box():
    last = torch.tensor([0.4, 0.2, 0.6, 0.8])
    hist = torch.zeros(2, 3, 4)
    hist[0, 2] = last
    cat = torch.tensor([[0.4, 0.2, 0.6, 0.8], [0.1, 0.2, 0.3, 0.5], [0.0, 0.0, 0.0, 0.0]]).expand(2, 3, 4)
    valid = torch.tensor([[1.0, 1.0, 0.0]]).expand(2, 3)
    f = track_cue_features(cat, valid, hist)  # (B, K, 6): seen, IoU, dcx, dcy, log height ratio, age / T
    torch.testing.assert_close(f[0, 0], torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 1 / 3]))
    assert f[0, 1, 1] == 0 and f[0, 1, 2] == pytest.approx(-0.3) and f[0, 1, 3] == pytest.approx(-0.15)
    assert f[0, 1, 4] == pytest.approx(torch.log(torch.tensor(0.3 / 0.6)).item())
    assert (f[0, 2] == 0).all()  # a padding row
    assert (f[1] == 0).all()  # nothing seen in the history


def _batch():
    ep = episode(0, 6, B, K)
    return window_batch(ep, 5, H, ep["slots"], M, [*INSTRUCTIONS, INSTRUCTIONS[0]])


def _policy(**switches):
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **switches))


def test_a_checkpoint_without_the_cue_loads_and_answers_as_before():
    plain, cued = _policy().eval(), _policy(track_cue=True).eval()
    missing, unexpected = cued.load_state_dict(plain.state_dict(), strict=False)
    assert missing and all(name.startswith("track_cue.") for name in missing) and not unexpected
    batch = _batch()
    with torch.no_grad():
        a, b = plain.predict_window(batch), cued.predict_window(batch)
    torch.testing.assert_close(a["refer_logits"], b["refer_logits"])
    torch.testing.assert_close(a["waypoints"], b["waypoints"])


def test_the_cue_learns_and_then_moves_the_referral(tmp_path):
    policy = _policy(track_cue=True).train()
    loss, _ = policy.forward(_batch())
    loss.backward()
    assert policy.track_cue.mlp[2].weight.grad.abs().sum() > 0  # the zero start gets a gradient
    policy.eval()
    batch = _batch()
    with torch.no_grad():
        zero_cue = policy.predict_window(batch)["refer_logits"]
        torch.nn.init.normal_(policy.track_cue.mlp[2].weight, std=1.0)  # as after training
        seen = policy.predict_window(batch)["refer_logits"]
    assert not torch.allclose(seen, zero_cue)
    policy.save_pretrained(tmp_path)
    loaded = RefertrackPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.track_cue
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict_window(batch)["refer_logits"], seen)


def test_the_cue_needs_tvbi():
    with pytest.raises(ValueError, match="track_cue=True needs use_tvbi=True"):
        tiny_config(track_cue=True, use_tvbi=False)
