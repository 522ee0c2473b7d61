"""Splits, instructions, suites and the catalog against the ground truth."""

import numpy as np
import pytest

from lerobot_refertrack.schema import ATTRIBUTES
from lerobot_refertrack.sim import episodes as E
from lerobot_refertrack.sim import instructions as I
from lerobot_refertrack.sim.scene import path_length


@pytest.mark.parametrize("seed", [3, 4])
def test_dt_distractors_differ_in_a_named_attribute(seed):
    ep = E.sample_episode("DT", seed)
    target = ep.humans[0]
    assert target.is_target and 2 <= len(ep.humans) <= 8 and ep.named_attributes
    for h in ep.humans[1:]:
        assert any(h.attributes[n] != target.attributes[n] for n in ep.named_attributes)
    words = set(I.tokenize(ep.instructions["train"]))
    assert words & {target.attributes["top_color"], target.attributes["bottom_color"]}


def test_at_distractors_are_identical_and_stt_is_alone():
    ep = E.sample_episode("AT", 5)
    assert len(ep.humans) >= 2 and ep.named_attributes == ()
    for h in ep.humans[1:]:
        assert h.attributes == ep.humans[0].attributes and h.skin == ep.humans[0].skin
    assert len(E.sample_episode("STT", 5).humans) == 1


def test_same_seed_same_episode_and_splits_differ():
    a, b = E.sample_episode("DT", 11), E.sample_episode("DT", 11)
    assert np.array_equal(a.humans[0].route, b.humans[0].route) and a.instructions == b.instructions
    assert not np.array_equal(a.humans[0].route, E.sample_episode("STT", 11).humans[0].route)


def test_instructions_use_the_verbs_and_the_vocabulary():
    vocab = I.instruction_vocabulary()
    rng = np.random.default_rng(0)
    seen_verbs = set()
    for _ in range(300):
        attrs = {k: v[int(rng.integers(len(v)))] for k, v in ATTRIBUTES.items()}
        for ph in I.PHRASINGS:
            text = I.make_instruction(attrs, I.choose_named(attrs, rng), rng, ph)
            toks = I.tokenize(text)
            assert set(toks) <= vocab, set(toks) - vocab
            seen_verbs |= {v for v in I.VERBS if f" {v} " in f" {text.lower()} "}
        assert set(I.tokenize(I.make_instruction(None, (), rng))) <= vocab
    assert seen_verbs == set(I.VERBS)
    with pytest.raises(ValueError, match="phrasing"):
        I.make_instruction(None, (), rng, "test")


def test_first_seen_instructions_are_told_from_described_ones():
    rng = np.random.default_rng(1)
    for _ in range(200):
        attrs = {k: v[int(rng.integers(len(v)))] for k, v in ATTRIBUTES.items()}
        for ph in I.PHRASINGS:
            assert I.is_first_seen(I.make_instruction(None, (), rng, ph))
            assert not I.is_first_seen(I.make_instruction(attrs, I.choose_named(attrs, rng), rng, ph))


def test_heldout_phrasings_are_apart_from_training():
    assert not set(I.TEMPLATES["train"]) & set(I.TEMPLATES["heldout"])
    assert not set(I.AMBIGUOUS["train"]) & set(I.AMBIGUOUS["heldout"])


@pytest.mark.parametrize("split", E.SPLITS)
def test_suites_are_versioned_disjoint_and_reproducible(split):
    suite = E.load_suite(split)
    eps = suite["episodes"]
    assert suite["version"] == E.SUITE_VERSION and len(eps) >= 100
    seeds = [e["seed"] for e in eps]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= E.TRAIN_SEED_LIMIT
    for e in eps[:2]:  # the generator still makes what the suite recorded
        ep = E.sample_episode(split, e["seed"])
        assert ep.instructions["train"] == e["instruction"] and len(ep.humans) - 1 == e["num_distractors"]
        assert path_length(ep.humans[0].route) == pytest.approx(e["target_route_m"], abs=1e-3)
    with pytest.raises(ValueError, match="unknown suite"):
        E.load_suite(split, "test")


def test_train_seeds_are_disjoint_from_val():
    seeds = E.train_seeds(1000)
    assert seeds[-1] < E.TRAIN_SEED_LIMIT <= E.suite_seed("STT", 0)
    with pytest.raises(ValueError):
        E.train_seeds(10, start=E.TRAIN_SEED_LIMIT)
    with pytest.raises(ValueError, match="unknown split"):
        E.sample_episode("XT", 0)


@pytest.mark.parametrize("split", ["STT", "DT"])
def test_an_off_centre_start_turns_only_the_robot(split):
    from dataclasses import replace

    from lerobot_refertrack.sim.scene import wrap_angle

    base = E.sample_episode(split, 7)
    turned = E.sample_episode(split, 7, replace(E.EpisodeConfig(), start_yaw_offset_deg=(20.0, 30.0)))
    facing = np.arctan2(*(base.humans[0].route[0] - base.robot_xy)[::-1])
    assert abs(wrap_angle(base.robot_yaw - facing)) < 1e-9  # the default (every val suite) faces the target
    assert 20.0 <= abs(np.degrees(wrap_angle(turned.robot_yaw - facing))) <= 30.0
    assert np.allclose(turned.robot_xy, base.robot_xy) and len(turned.humans) == len(base.humans)
    for a, b in zip(turned.humans, base.humans):  # every other draw as it was
        assert a.attributes == b.attributes and np.allclose(a.route, b.route)
    with pytest.raises(ValueError, match="start_yaw_offset_deg"):
        E.start_yaw_offset(7, (30.0, 20.0))
