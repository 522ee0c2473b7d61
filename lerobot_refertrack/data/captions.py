"""Captions from a simulated person's attribute ids (``schema.ATTRIBUTES``), for Refer-QA and instructions."""

from __future__ import annotations

import numpy as np

from lerobot_refertrack import schema


def attribute_values(attributes: np.ndarray) -> dict[str, str]:
    """Maps an ``(A,)`` array of class ids to ``{attribute name: value}``; a clear error on a bad id."""
    ids = np.asarray(attributes).reshape(-1)
    if ids.shape != (len(schema.ATTRIBUTE_NAMES),):
        raise ValueError(f"attributes must have shape ({len(schema.ATTRIBUTE_NAMES)},), got {ids.shape}")
    out = {}
    for name, value, card in zip(schema.ATTRIBUTE_NAMES, ids, schema.ATTRIBUTE_CARDINALITY):
        if not 0 <= int(value) < card:
            raise ValueError(f"attribute {name!r} id {int(value)} is out of range [0, {card})")
        out[name] = schema.ATTRIBUTES[name][int(value)]
    return out


# the attributes every caption of ``caption_from_attributes`` names (height is named only sometimes, build never):
# two people who differ in one of these never share a caption
CAPTIONED_ATTRIBUTES: tuple[str, ...] = ("top_color", "top_kind", "bottom_color", "bottom_kind", "headwear", "bag")


def captioned_key(attributes: np.ndarray) -> tuple[int, ...]:
    """The ``CAPTIONED_ATTRIBUTES`` ids of an ``(A,)`` attribute-id array, as a tuple (a caption's identity)."""
    ids = np.asarray(attributes).reshape(-1)
    return tuple(int(ids[schema.ATTRIBUTE_NAMES.index(n)]) for n in CAPTIONED_ATTRIBUTES)


def article(word: str) -> str:
    """``an`` before a vowel sound (by its first letter), else ``a``."""
    return "an" if word[:1].lower() in "aeiou" else "a"


def caption_from_attributes(attributes: np.ndarray, rng: np.random.Generator | None = None) -> str:
    """A noun phrase naming the clothes, then (when present) the headwear and bag; body traits with ``rng``'s coin.

    Example: ``"the person in a red t-shirt and blue pants, wearing a cap, with a backpack"``.
    """
    v = attribute_values(attributes)
    who = "person"
    if rng is not None and rng.uniform() < 0.3 and v["height"] != "average":
        who = f"{v['height']} person"
    top = f"{article(v['top_color'])} {v['top_color']} {v['top_kind']}"
    text = f"the {who} in {top} and {v['bottom_color']} {v['bottom_kind']}"
    if v["headwear"] != "none":
        text += f", wearing a {v['headwear']}"
    if v["bag"] != "none":
        text += f", with a {v['bag']}"
    return text


def normalize_caption(caption: str) -> str:
    """Trims a free-text caption to fit ``schema.REFER_QA_PROMPT``: no surrounding space, no final period."""
    text = " ".join(str(caption).split()).rstrip(".")
    if not text:
        raise ValueError("caption is empty")
    acronym = len(text) > 1 and text[:2].isalpha() and text[:2].isupper()
    return text if acronym else text[0].lower() + text[1:]
