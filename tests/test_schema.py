"""The flat catalog: the one conversion between the dataset's (4K,) vector and the (K, 4) rows, both ways."""

import numpy as np
import pytest
import torch

from lerobot_refertrack import schema


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_rows_to_flat_and_back(lib):
    rows = np.arange(2 * 3 * 5 * 4, dtype=np.float32).reshape(2, 3, 5, 4)  # (B, T, K, 4)
    rows = torch.from_numpy(rows) if lib == "torch" else rows
    flat = schema.catalog_boxes_flat(rows)
    assert tuple(flat.shape) == (2, 3, 20) and type(flat) is type(rows)
    # slot k is [4k, 4k + 4) of the flat vector, in the order the names give
    names = schema.catalog_box_names(5)
    assert names[4 * 3 : 4 * 3 + 4] == ["slot3.x1", "slot3.y1", "slot3.x2", "slot3.y2"]
    assert flat[1, 2, 4 * 3 + 2] == rows[1, 2, 3, 2]
    back = schema.catalog_boxes_rows(flat)
    assert tuple(back.shape) == (2, 3, 5, 4) and (back == rows).all()
    # and from flat first: one frame of a dataset
    one = flat[0, 0]
    assert (schema.catalog_boxes_flat(schema.catalog_boxes_rows(one)) == one).all()
    assert tuple(schema.catalog_boxes_rows(one).shape) == (5, 4)


def test_the_conversion_names_a_bad_shape():
    with pytest.raises(ValueError, match=r"rows must have shape \(\.\.\., K, 4\), got \(5, 3\)"):
        schema.catalog_boxes_flat(np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., 4K\), got \(2, 10\)"):
        schema.catalog_boxes_rows(np.zeros((2, 10)))


def test_as_catalog_rows_tells_the_layouts_apart():
    k = 3
    assert schema.as_catalog_rows(torch.zeros(7, 4), k).shape == (7, 4)  # the env's rows, any N
    assert schema.as_catalog_rows(torch.zeros(2, 5, 4), k).shape == (2, 5, 4)
    assert schema.as_catalog_rows(torch.zeros(12), k).shape == (3, 4)  # a dataset frame
    assert schema.as_catalog_rows(torch.zeros(2, 8, 12), k).shape == (2, 8, 3, 4)  # a training window
    with pytest.raises(
        ValueError, match=r"flat \(\.\.\., 4K\) with K=num_slots=3 \(last axis 12\), got shape \(2, 8\)"
    ):
        schema.as_catalog_rows(torch.zeros(2, 8), k)
    with pytest.raises(ValueError, match="num_slots must be >= 2"):
        schema.as_catalog_rows(torch.zeros(4), 1)


def test_dataset_features_are_named_vectors():
    feats = schema.dataset_features(num_slots=5, image_size=64)
    assert feats[schema.CATALOG_BOXES_KEY]["shape"] == (20,)
    assert feats[schema.CATALOG_BOXES_KEY]["names"] == schema.catalog_box_names(5)
    assert feats[schema.CATALOG_VALID_KEY]["names"] == ["slot0", "slot1", "slot2", "slot3", "slot4"]
    for key, spec in feats.items():  # LeRobot's dataset tools write and reduce non-image features as 1-D vectors
        if key == schema.IMAGE_KEY:
            continue
        assert len(spec["shape"]) == 1 and len(spec["names"]) == spec["shape"][0], key
