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
