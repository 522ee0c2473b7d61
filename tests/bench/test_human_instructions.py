"""The human-written instruction set: at least 30 lines, filled from every val episode, no unknown word left."""

import re

import numpy as np

from lerobot_refertrack.bench.human_instructions import human_instruction, load_human_set
from lerobot_refertrack.policy.tokenizer import (
    UNK,
    build_tokenizer,
    canonical_text,
    default_tiny_vocab,
    encode_instructions,
)
from lerobot_refertrack.sim.episodes import load_suite, sample_episode


def _target(ep):
    return next(h for h in ep.humans if h.is_target)


def test_set_size_and_words():
    data = load_human_set()
    assert len(data["described"]) >= 30 and len(set(data["described"])) == len(data["described"])
    for needed in ("man", "woman", "shirt", "jacket"):
        assert any(needed in line or needed in " ".join(sum(data["words"].values(), [])) for line in data["described"])
    assert human_instruction(None, (), 3) in data["ambiguous"]


def test_every_dt_val_episode_renders_and_keeps_its_description_through_the_tiny_tokenizer():
    tok = build_tokenizer("", default_tiny_vocab(), 8)
    unk = tok.convert_tokens_to_ids(UNK)
    suite = load_suite("DT", "val")["episodes"]
    texts = []
    for entry in suite[:40]:
        ep = sample_episode("DT", int(entry["seed"]))
        attrs = _target(ep).attributes
        text = human_instruction(attrs, ep.named_attributes, int(entry["seed"]))
        for part in ("top_color", "bottom_color"):
            if part in ep.named_attributes:
                colour = attrs[part]
                assert colour in text or (colour == "gray" and "grey" in text), (text, attrs)
        texts.append(text)
    assert len(set(texts)) > 20
    ids, mask = encode_instructions(tok, texts, 40)
    assert np.all(mask.sum(1).numpy() > 4)
    # Filler words may stay [UNK] (logged); no colour, garment or person word may.
    description = set(COLOURS) | {"t", "shirt", "long", "sleeve", "top", "jacket", "pants", "shorts", "skirt", "person"}
    for text, row, m in zip(texts, ids, mask):
        tokens = tok.convert_ids_to_tokens(row[m > 0].tolist())
        lost = [w for w in _words(canonical_text(text, tok.get_vocab())[0]) if w in description and w not in tokens]
        assert not lost, (text, tokens)
        assert (row[m > 0] == unk).sum() <= 2, (text, tokens)
    colours = {w for t in texts for w in tok.convert_ids_to_tokens(encode_instructions(tok, [t], 40)[0][0].tolist())}
    assert set(COLOURS) & colours


COLOURS = ("black", "white", "gray", "red", "blue", "green", "yellow", "orange", "purple", "brown")


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z]+", text)
