"""driver_history_prob: a share of navigation rows reads its TVBI history from the recorded driver's queue
(schema.TVBI_BOX_KEY, a refertrack-dagger round's own referrals) instead of the labels, the label kept on the target.
Only in training, never on Refer-QA rows, and a batch without the column is refused."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, history_boxes, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

K = 4


def _batch(n: int) -> dict:
    ep = episode(0, 6, n, K)
    batch = window_batch(ep, 5, 4, ep["slots"], 4, [INSTRUCTIONS[0]] * n)
    queued = torch.rand(batch[schema.TARGET_BOX_KEY].shape) * 0.4  # (B, H, 4): the driver's own boxes
    queued[:, :, 2:] += 0.5
    batch[schema.TVBI_BOX_KEY] = queued
    return batch


def test_drawn_rows_read_the_drivers_queue_and_refer_qa_rows_never_do():
    torch.manual_seed(0)
    batch = _batch(8)
    batch[schema.SAMPLE_IS_QA_KEY] = (torch.arange(8) >= 4).float().view(8, 1, 1).expand(8, 4, 1)  # 4 Refer-QA rows
    base = tiny_config(num_slots=K, wrong_target_rate=0.0, history_dropout=0.0)
    labels = history_boxes(RefertrackPolicy(base).train(), batch)
    policy = RefertrackPolicy(tiny_config(num_slots=K, wrong_target_rate=0.0, driver_history_prob=1.0)).train()
    hist = history_boxes(policy, batch)
    torch.testing.assert_close(hist[:4], batch[schema.TVBI_BOX_KEY][:4, :-1])  # (4, H-1, 4): the queue, not labels
    assert not torch.allclose(hist[:4], labels[:4])
    assert (hist[4:] == 0).all()
    assert history_boxes(policy.eval(), batch).equal(labels)  # evaluation never rewrites the history
    loss, logs = policy.train().forward(batch)  # the label stays the target's
    assert torch.isfinite(loss) and logs["loss_refer"] > 0


def test_a_share_of_the_rows_is_drawn():
    torch.manual_seed(1)
    batch = _batch(64)
    policy = RefertrackPolicy(tiny_config(num_slots=K, wrong_target_rate=0.0, driver_history_prob=0.5)).train()
    hist = history_boxes(policy, batch)
    drawn = (hist == batch[schema.TVBI_BOX_KEY][:, :-1]).flatten(1).all(-1)  # (B,)
    assert 16 <= int(drawn.sum()) <= 48


def test_a_batch_without_the_column_is_refused():
    batch = _batch(2)
    del batch[schema.TVBI_BOX_KEY]
    policy = RefertrackPolicy(tiny_config(num_slots=K, driver_history_prob=0.5)).train()
    with pytest.raises(ValueError, match="observation.tvbi.box"):
        policy.forward(batch)
    bad = _batch(2)
    bad[schema.TVBI_BOX_KEY][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="observation.tvbi.box contains NaN"):
        policy.forward(bad)


@pytest.mark.parametrize(
    "override, message",
    [
        ({"driver_history_prob": -0.1}, "driver_history_prob must be in"),
        ({"driver_history_prob": 0.5, "use_tvbi": False}, "driver_history_prob=0.5 needs use_tvbi"),
    ],
)
def test_bad_values_are_refused(override, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(num_slots=K, **override)
