"""refer_absent_weight: the refer CE of rows labelled <NO_EXIST> while the current catalog holds someone weighs
1 + w; refer_declined_weight: rows labelled with a catalog row that the model answers with <NO_EXIST> weigh 1 + w;
every other row weighs 1, and 0 is the plain mean."""

import pytest
import torch
import torch.nn.functional as F
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 3, 4, 4, 4


def _batch() -> dict:
    ep = episode(0, H, B, K, n_valid=3)
    ep["valid"][-1] = torch.tensor([[1.0, 1.0, 0, 0], [1.0, 0, 0, 0], [0, 0, 0, 0]])  # row 2: nobody in view
    ep["slots"][-1] = torch.tensor([K, 0, K])  # hidden among others / a person / hidden, nobody in view
    return window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS[:1] * B)


def _policy(weight: float, declined: float = 0.0) -> RefertrackPolicy:
    torch.manual_seed(0)
    cfg = tiny_config(
        num_slots=K, history_len=H, num_waypoints=M, refer_absent_weight=weight, refer_declined_weight=declined
    )
    return RefertrackPolicy(cfg)


def test_only_no_exist_rows_with_people_in_view_weigh_more():
    batch = _batch()
    plain = _policy(0.0).eval()
    with torch.no_grad():
        out = plain.predict_window(batch)
        ce = F.cross_entropy(out["refer_logits"].float(), out["slot_label"], reduction="none")  # (B,)
        _, logs0 = plain.forward(batch)
        _, logs3 = _policy(3.0).eval().forward(batch)
    assert logs0["loss_refer"] == pytest.approx(ce.mean().item(), rel=1e-5)
    expected = (ce * torch.tensor([4.0, 1.0, 1.0])).mean()
    assert logs3["loss_refer"] == pytest.approx(expected.item(), rel=1e-5)


def test_only_shown_targets_the_model_refuses_weigh_more():
    batch = _batch()
    batch[schema.TARGET_SLOT_KEY][:, -1, 0] = torch.tensor([0, 0, K])  # two shown targets, one hidden (nobody in view)
    policy = _policy(0.0, declined=2.0).eval()
    with torch.no_grad():
        out = policy.predict_window(batch)
        logits = out["refer_logits"].float()
        logits[0, K], logits[1, K] = 1e3, -1e3  # row 0: the model refuses its target; row 1: it does not
        ce = F.cross_entropy(logits, out["slot_label"], reduction="none")  # (B,)
        policy.predict_window = lambda *_a, **_k: {**out, "refer_logits": logits}
        _, logs = policy.forward(batch)
    assert out["slot_label"].tolist() == [0, 0, K]
    assert logs["loss_refer"] == pytest.approx((ce * torch.tensor([3.0, 1.0, 1.0])).mean().item(), rel=1e-5)


@pytest.mark.parametrize("field", ["refer_absent_weight", "refer_declined_weight"])
@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_a_negative_or_nan_weight_is_refused(field, bad):
    with pytest.raises(ValueError, match=f"{field} must be >= 0"):
        tiny_config(**{field: bad})
