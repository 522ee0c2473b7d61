import numpy as np
import pytest

from lerobot_refertrack.perception.catalog import build_catalog, shuffle_catalog
from lerobot_refertrack.schema import ATTRIBUTE_CARDINALITY, ATTRIBUTES, dataset_features


def test_catalog_keeps_largest_normalizes_and_pads():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 50, 100], [10, 10, 30, 30]], dtype=float)
    cat = build_catalog(boxes, (100, 200), num_slots=2, track_ids=np.array([7, 8, 9]))
    assert cat.track_id.tolist() == [8, 9]
    np.testing.assert_allclose(cat.boxes[0], [0, 0, 0.5, 0.5])
    assert cat.valid.tolist() == [1.0, 1.0]
    assert cat.slot_of_track(9) == 1 and cat.slot_of_track(7) == 2


def test_catalog_empty_and_padding():
    cat = build_catalog(np.zeros((0, 4)), (64, 64), num_slots=3)
    assert cat.valid.sum() == 0 and (cat.boxes == 0).all() and (cat.track_id == -1).all()
    assert cat.slot_of_track(-1) == 3


@pytest.mark.parametrize(
    "bad, msg",
    [([[0, 0, float("nan"), 1]], "not finite"), ([[5, 5, 1, 9]], "inverted"), ([[1, 2, 3]], "shape")],
)
def test_catalog_rejects_bad_boxes(bad, msg):
    with pytest.raises(ValueError, match=msg):
        build_catalog(np.array(bad), (64, 64), num_slots=4)


def test_shuffle_is_deterministic_permutation():
    cat = build_catalog(np.array([[0, 0, 10, 10], [0, 0, 20, 20]]), (64, 64), 4, np.array([1, 2]))
    a = shuffle_catalog(cat, np.random.default_rng(3))
    b = shuffle_catalog(cat, np.random.default_rng(3))
    assert a.track_id.tolist() == b.track_id.tolist()
    assert sorted(a.track_id.tolist()) == sorted(cat.track_id.tolist())


def test_schema_features():
    feats = dataset_features(num_slots=5, image_size=64)
    assert feats["observation.catalog.boxes"]["shape"] == (20,)  # flat: 5 slots x 4 (tests/test_schema.py)
    assert feats["observation.target.attributes"]["shape"] == (len(ATTRIBUTES),)
    assert len(ATTRIBUTE_CARDINALITY) == len(ATTRIBUTES)
    with pytest.raises(ValueError, match="num_slots"):
        dataset_features(0, 64)
