"""wrong_track_prob: a share of described navigation rows gets one distractor's track as its whole TVBI history, the
label kept on the target. The distractor is followed by its tracker id, never the label's row, only rows that
describe their target are touched, only in training, and a batch without the track ids is refused."""

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, history_boxes, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.wrong_track import distractor_track

K = 4


def _box(x: float) -> list[float]:
    return [x, 0.2, x + 0.2, 0.8]


def _window():
    """One row, 3 frames. Current frame: target (id 5) in row 0, distractor id 7 in row 1, id 9 in row 2 (never in
    the history). History: id 7 in row 2 of frame 0, absent from frame 1, in row 3 of frame 2 (ids move between rows,
    as a detector's catalog order does)."""
    cat = torch.zeros(1, 4, K, 4)
    valid = torch.zeros(1, 4, K)
    track_id = torch.full((1, 4, K), -1)
    layout = {0: {0: 5, 2: 7}, 1: {0: 5}, 2: {0: 5, 3: 7}, 3: {0: 5, 1: 7, 2: 9}}  # frame -> row -> id
    for f, rows in layout.items():
        for r, i in rows.items():
            cat[0, f, r] = torch.tensor(_box(0.1 * f + 0.05 * i))
            valid[0, f, r] = 1
            track_id[0, f, r] = i
    return cat, valid, track_id


def test_the_distractor_is_followed_by_its_id_across_the_history():
    cat, valid, track_id = _window()
    torch.manual_seed(0)
    for _ in range(10):  # id 9 is never in the history and row 0 is the label: always id 7
        boxes, swapped = distractor_track(cat, valid, track_id, torch.tensor([0]), torch.tensor([True]), 1.0)
        assert swapped.tolist() == [True]
        torch.testing.assert_close(boxes[0, 0], cat[0, 0, 2])
        assert (boxes[0, 1] == 0).all()  # the distractor was not in that frame's catalog: "not seen"
        torch.testing.assert_close(boxes[0, 2], cat[0, 2, 3])


def test_rows_without_a_seen_distractor_or_not_chosen_are_left_alone():
    cat, valid, track_id = _window()
    boxes, swapped = distractor_track(cat, valid, track_id, torch.tensor([0]), torch.tensor([False]), 1.0)
    assert not swapped.any() and (boxes == 0).all()
    track_id[:, :-1] = torch.where(track_id[:, :-1] == 7, 8, track_id[:, :-1])  # id 7 only appears now
    _, swapped = distractor_track(cat, valid, track_id, torch.tensor([0]), torch.tensor([True]), 1.0)
    assert not swapped.any()
    _, swapped = distractor_track(cat, valid, track_id, torch.tensor([0]), torch.tensor([True]), 0.0)
    assert not swapped.any()


def test_the_label_row_is_never_the_distractor():
    cat, valid, track_id = _window()
    torch.manual_seed(1)
    for _ in range(10):  # label on id 7's row: the only other seen id is the target's own 5
        boxes, swapped = distractor_track(cat, valid, track_id, torch.tensor([1]), torch.tensor([True]), 1.0)
        assert swapped.all()
        torch.testing.assert_close(boxes[0], cat[0, :-1, 0])


def _batch(task: list[str]) -> dict:
    ep = episode(0, 6, len(task), K)
    batch = window_batch(ep, 5, 4, ep["slots"], 4, task)
    valid = batch[schema.CATALOG_VALID_KEY]
    batch[schema.CATALOG_TRACK_ID_KEY] = torch.arange(K).expand_as(valid).masked_fill(valid == 0, -1)  # (B, H, K)
    return batch


def test_only_described_rows_get_a_distractor_and_only_in_training():
    torch.manual_seed(0)
    task = [INSTRUCTIONS[0]] * 6 + [INSTRUCTIONS[1]] * 6  # described, then "the first person you see"
    batch = _batch(task)
    labels = history_boxes(RefertrackPolicy(tiny_config(num_slots=K, wrong_target_rate=0.0)).train(), batch)
    policy = RefertrackPolicy(tiny_config(num_slots=K, wrong_target_rate=0.0, wrong_track_prob=1.0)).train()
    hist = history_boxes(policy, batch)
    changed = (hist != labels).flatten(1).any(-1)  # (B,)
    assert changed[:6].any() and not changed[6:].any()
    assert history_boxes(policy.eval(), batch).equal(labels)  # evaluation never rewrites the history
    loss, logs = policy.train().forward(batch)  # the label stays the target's: the loss is the usual one
    assert torch.isfinite(loss) and logs["loss_refer"] > 0


def test_a_batch_without_track_ids_is_refused():
    batch = _batch([INSTRUCTIONS[0]] * 2)
    del batch[schema.CATALOG_TRACK_ID_KEY]
    policy = RefertrackPolicy(tiny_config(num_slots=K, wrong_track_prob=0.5)).train()
    with pytest.raises(ValueError, match="observation.catalog.track_id"):
        policy.forward(batch)


@pytest.mark.parametrize(
    "override, message",
    [
        ({"wrong_track_prob": 1.5}, "wrong_track_prob must be in"),
        ({"wrong_track_prob": 0.5, "use_tvbi": False}, "use_tvbi"),
    ],
)
def test_bad_values_are_refused(override, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(num_slots=K, **override)
