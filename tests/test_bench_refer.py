"""refertrack-bench refer: the catalog case it groups by."""

import torch

from lerobot_refertrack.bench.refer import most_central_slot


def test_most_central_slot_skips_invalid_rows():
    boxes = torch.tensor(
        [
            [[0.0, 0.0, 0.2, 0.5], [0.45, 0.1, 0.6, 0.9], [0.48, 0.0, 0.52, 0.3]],  # row 2 is nearest, but padding
            [[0.7, 0.0, 0.9, 0.5], [0.0, 0.1, 0.1, 0.9], [0.0, 0.0, 0.0, 0.0]],
        ]
    )  # (B=2, K=3, 4)
    valid = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    assert most_central_slot(boxes, valid).tolist() == [1, 0]
    assert most_central_slot(boxes, torch.ones(2, 3)).tolist() == [2, 0]


def test_groups_split_frames_by_catalog_case():
    import numpy as np

    from lerobot_refertrack.bench.refer import _groups

    is_qa = np.array([False, False, False, True])
    n_valid = np.array([1, 4, 5, 4])
    absent = np.array([False, False, True, False])
    central = np.array([True, False, False, True])
    first_seen = np.array([False, True, False, False])
    g = _groups(is_qa, n_valid, absent, central, first_seen)
    assert g["nav, >=4 valid slots, target present"].tolist() == [False, True, False, False]
    assert g["nav, >=2 valid, target is not the most central"].tolist() == [False, True, False, False]
    assert g["nav, ... of which the target is the first seen"].tolist() == [False, True, False, False]
    assert not g["nav, ... of which the target is described"].any()
    assert g["nav, target absent"].tolist() == [False, False, True, False]
    assert g["qa, >=4 valid slots, target present"].tolist() == [False, False, False, True]


def test_the_distractor_mode_rewrites_described_nav_histories_only():
    from lerobot_refertrack import schema
    from lerobot_refertrack.bench.refer import _with_history

    b, t, k = 3, 3, 3
    cat = torch.zeros(b, t, k, 4)
    cat[..., 0, :] = torch.tensor([0.4, 0.2, 0.6, 0.8])  # the target, id 0
    cat[..., 1, :] = torch.tensor([0.0, 0.2, 0.2, 0.8])  # a distractor, id 1, in every frame
    valid = torch.zeros(b, t, k)
    valid[..., :2] = 1
    batch = {
        schema.CATALOG_BOXES_KEY: cat,
        schema.CATALOG_VALID_KEY: valid,
        schema.CATALOG_TRACK_ID_KEY: torch.tensor([0, 1, -1]).expand(b, t, k),
        schema.TARGET_SLOT_KEY: torch.zeros(b, 1, dtype=torch.long),
        schema.TARGET_BOX_KEY: cat[:, :, 0].clone(),  # (B, T, 4) the labels' track
        schema.SAMPLE_IS_QA_KEY: torch.tensor([[0.0], [1.0], [0.0]]),
    }
    out, keep = _with_history(batch, "a distractor's track", [False, False, True])
    assert keep.tolist() == [True, False, False]  # a Refer-QA row and a "first person you see" row are not measured
    torch.testing.assert_close(out[schema.TARGET_BOX_KEY][0, :-1], cat[0, :-1, 1])  # the distractor's boxes
    torch.testing.assert_close(out[schema.TARGET_BOX_KEY][:, -1], cat[:, -1, 0])  # the current label is kept
    same, keep = _with_history(batch, "history", [False] * b)
    assert same is batch and keep.all()
    none, _ = _with_history(batch, "no history", [False] * b)
    assert schema.TARGET_BOX_KEY not in none


def test_the_drivers_queue_mode_measures_nav_frames_whose_queue_differs_from_the_labels():
    from lerobot_refertrack import schema
    from lerobot_refertrack.bench.refer import _with_history

    b, t = 3, 3
    labels = torch.tensor([0.4, 0.2, 0.6, 0.8]).expand(b, t, 4).clone()  # (B, T, 4) the target's track
    queued = labels.clone()
    queued[0, 1] = 0.0  # row 0: the driver refused the target one step
    queued[2, 0] = torch.tensor([0.0, 0.2, 0.2, 0.8])  # row 2 is Refer-QA: never measured
    batch = {
        schema.CATALOG_VALID_KEY: torch.ones(b, t, 2),
        schema.TARGET_BOX_KEY: labels,
        schema.SAMPLE_IS_QA_KEY: torch.tensor([[0.0], [0.0], [1.0]]),
    }
    out, keep = _with_history(batch, "the driver's queue", [False] * b)
    assert keep.tolist() == [False, False, False]  # no column: a dataset from before it, nothing measured
    batch[schema.TVBI_BOX_KEY] = queued
    out, keep = _with_history(batch, "the driver's queue", [False] * b)
    assert keep.tolist() == [True, False, False]  # row 1's queue is the labels' track
    torch.testing.assert_close(out[schema.TARGET_BOX_KEY][:, :-1], queued[:, :-1])
    torch.testing.assert_close(out[schema.TARGET_BOX_KEY][:, -1], labels[:, -1])  # the current label is kept
