"""What the tiny word-level tokenizer does with a word it does not know, and the fix (synonyms, inflections, a log)."""

import logging

import numpy as np

from lerobot_refertrack.policy import tokenizer as T
from lerobot_refertrack.sim.episodes import sample_episode
from lerobot_refertrack.sim.instructions import make_instruction


def _tok():
    return T.build_tokenizer("", T.default_tiny_vocab(), 4)


def _tokens(tok, text):
    ids, mask = T.encode_instructions(tok, [text], 40)
    return tok.convert_ids_to_tokens(ids[0][mask[0] > 0].tolist())


def test_without_the_fix_an_unknown_word_is_one_blind_token():
    tok = _tok()
    raw = tok("follow the guy in the red tee", add_special_tokens=False)["input_ids"]
    assert tok.convert_ids_to_tokens(raw) == ["follow", "the", T.UNK, "in", "the", "red", T.UNK]


def test_everyday_words_map_onto_trained_words():
    tok = _tok()
    assert _tokens(tok, "Follow the guy in the red tee and blue jeans.") == (
        "follow the person in the red t - shirt and blue pants .".split()
    )
    assert _tokens(tok, "tail the woman in a grey long-sleeved shirt") == (
        "follow the person in a gray long - sleeve top".split()
    )
    assert _tokens(tok, "chase the lady wearing jackets") == "chase the person wearing jacket".split()  # inflection


def test_a_word_left_unknown_is_logged_once_and_the_description_survives(caplog):
    tok = _tok()
    T._WARNED.discard("zorblax")
    with caplog.at_level(logging.WARNING, logger=T.__name__):
        tokens = _tokens(tok, "zorblax the person in a red top")
        _tokens(tok, "zorblax the person in a blue top")
    assert tokens == [T.UNK, "the", "person", "in", "a", "red", "top"]
    assert sum("zorblax" in r.getMessage() for r in caplog.records) == 1


def test_generated_instructions_are_unchanged_by_the_fix():
    """No synonym touches a word the generator writes, so checkpoints trained on its text tokenize as before."""
    tok = _tok()
    vocab = tok.get_vocab()
    for seed in range(60):
        split = ("STT", "DT", "AT")[seed % 3]
        ep = sample_episode(split, seed)
        target = next(h for h in ep.humans if h.is_target)
        for phrasing in ("train", "heldout"):
            rng = np.random.default_rng(seed)
            text = make_instruction(None if split == "AT" else target.attributes, ep.named_attributes, rng, phrasing)
            fixed, unknown = T.canonical_text(text, vocab)
            assert fixed == text.lower() and not unknown, (text, fixed, unknown)


def test_synonym_targets_are_in_the_vocabulary_and_the_file_is_checked():
    vocab = set(T.default_tiny_vocab())
    for _, value in T.tiny_synonyms():
        fixed, unknown = T.canonical_text(value, vocab)
        assert not unknown, value
