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
