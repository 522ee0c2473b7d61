"""Refer-QA from the simulator: rendered, masked person crops with attribute captions, and the captions alone."""

import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data.captions import caption_from_attributes, captioned_key, normalize_caption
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
    np.testing.assert_array_equal(src.attributes_of(5), crop.attributes)  # the same, without rendering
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
    alike = compose(src, np.random.default_rng(4), ReferQAConfig(num_slots=10, canvas_size=128, alike_prob=1.0))
    keys = [captioned_key(q.attributes) for q in alike.queries]
    assert len(set(keys)) == len(keys)  # no two people, the absent one included, share a caption
    # queries are shuffled, so keys[0] is any of them: two people within 2 of one anchor are within 4 of each other
    assert all(1 <= sum(a != b for a, b in zip(k, keys[0])) <= 4 for k in keys[1:])
    src.close()


class _AttributeSource:
    """A person source that only knows attributes: person i's ids come from rng(i) (no images)."""

    num_persons, num_backgrounds = 100_000, 1

    def identity(self, index: int) -> int:
        return int(index)

    def attributes_of(self, index: int) -> np.ndarray:
        rng = np.random.default_rng([index, 7])
        return np.array([rng.integers(c) for c in schema.ATTRIBUTE_CARDINALITY], dtype=np.int64)


def test_alike_picks_differ_from_the_anchor_in_few_captioned_attributes():
    from lerobot_refertrack.data.referqa import alike_picks, distinct_picks

    src = _AttributeSource()
    for seed in range(20):
        cfg = ReferQAConfig(num_slots=8, persons_range=(2, 5), alike_prob=1.0, alike_max_diff=1 + seed % 2)
        picks = alike_picks(src, 6, np.random.default_rng(seed), cfg)
        keys = [captioned_key(src.attributes_of(i)) for i in picks]
        assert len(picks) == 6 and len(set(keys)) == 6 and len(set(picks)) == 6
        assert all(1 <= sum(a != b for a, b in zip(k, keys[0])) <= cfg.alike_max_diff for k in keys[1:])
    # random people (the paper's draw) are rarely that close: the check above could fail
    far = [distinct_picks(src, 6, np.random.default_rng(s)) for s in range(20)]
    close = [
        sum(a != b for a, b in zip(captioned_key(src.attributes_of(i)), captioned_key(src.attributes_of(p[0])))) <= 2
        for p in far
        for i in p[1:]
    ]
    assert np.mean(close) < 0.2
    with pytest.raises(ValueError, match="found .* of 6 alike people in 3 draws"):
        alike_picks(src, 6, np.random.default_rng(0), ReferQAConfig(num_slots=8, alike_prob=1.0, alike_tries=3))


def test_alike_config_and_sources_are_checked(tmp_path):
    sys.path.insert(0, str(Path(__file__).parent))
    from referqa_fixtures import make_synth_pedes

    from lerobot_refertrack.data.sources import SynthPedesSource

    with pytest.raises(ValueError, match="alike_prob must be in \\[0, 1\\], got 1.5"):
        ReferQAConfig(alike_prob=1.5)
    with pytest.raises(ValueError, match="alike_max_diff must be in \\[1, 6\\].*got 0"):
        ReferQAConfig(alike_max_diff=0)
    src = SynthPedesSource(make_synth_pedes(tmp_path / "sp"))
    with pytest.raises(ValueError, match="needs a person source with attributes_of.*SynthPedesSource"):
        compose(src, np.random.default_rng(0), ReferQAConfig(num_slots=8, alike_prob=1.0))
