"""Refer-QA from the simulator: rendered, masked person crops with attribute captions, and the captions alone."""

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data.captions import caption_from_attributes, normalize_caption
from lerobot_refertrack.data.referqa import ReferQAConfig, compose


def _ids(**values):
    ids = np.zeros(len(schema.ATTRIBUTE_NAMES), dtype=np.int64)
    for name, value in values.items():
        ids[schema.ATTRIBUTE_NAMES.index(name)] = schema.ATTRIBUTES[name].index(value)
    return ids


def test_captions_name_the_attributes():
    text = caption_from_attributes(_ids(top_color="orange", top_kind="jacket", bottom_color="blue", bag="backpack"))
    assert text == "the person in an orange jacket and blue pants, with a backpack"
    with pytest.raises(ValueError, match="top_color"):
        caption_from_attributes(np.full(len(schema.ATTRIBUTE_NAMES), 99))
    assert normalize_caption("  A woman in a red coat. ") == "a woman in a red coat"
    assert normalize_caption("UN worker") == "UN worker"


def test_sim_source_renders_people_matching_their_caption():
    pytest.importorskip("lerobot_refertrack.sim.world")
    from lerobot_refertrack.data.sim_source import SimPersonSource, SimSourceConfig
    from lerobot_refertrack.sim.humans import COLORS_RGB

    src = SimPersonSource(SimSourceConfig(seed=0, render_size=128, num_scenes=2))
    rng = np.random.default_rng(0)
    crop = src.person(5, rng)
    assert crop.rgb.ndim == 3 and crop.mask.shape == crop.rgb.shape[:2] and crop.mask.mean() > 0.2
    again = src.person(5, np.random.default_rng(1))
    np.testing.assert_array_equal(again.attributes, crop.attributes)  # an index is an identity
    top = schema.ATTRIBUTES["top_color"][int(crop.attributes[0])]
    assert f" {top} " in crop.caption
    # the torso colour appears among the person's pixels
    pix = crop.rgb[crop.mask].astype(float) / 255.0
    want = np.asarray(COLORS_RGB[top])
    assert (np.abs(pix - want).max(axis=1) < 0.35).mean() > 0.05
    bg = src.background(0, rng)
    assert bg.shape == (128, 128, 3)
    comp = compose(src, np.random.default_rng(3), ReferQAConfig(num_slots=10, canvas_size=128))
    assert comp.image.shape == (128, 128, 3) and sum(q.slot == 10 for q in comp.queries) == 1
    assert all((q.attributes >= 0).all() for q in comp.queries)
    src.close()
