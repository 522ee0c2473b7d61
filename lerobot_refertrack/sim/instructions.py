"""Instructions from the target's attributes: EVT-Bench's seven verbs, varied phrasing, and a held-out phrasing set.

Two phrasing sets: ``"train"`` (used by the data collector and, by default, the val suites) and ``"heldout"`` (never
used for training data; the suites also store the held-out wording of each episode for a phrasing-generalization eval).
Every instruction is lower-case-tokenizable by ``tokenize`` (plain words, hyphenated words such as ``t-shirt``, and
punctuation); ``instruction_vocabulary()`` lists every token the generator can emit.
"""

from __future__ import annotations

import re

import numpy as np

from lerobot_refertrack.schema import ATTRIBUTES

VERBS: tuple[str, ...] = ("follow", "track", "pursue", "chase", "go after", "walk after", "stay behind")
PHRASINGS: tuple[str, ...] = ("train", "heldout")

# {verb} and {desc}; the first letter of the result is capitalised.
TEMPLATES: dict[str, tuple[str, ...]] = {
    "train": (
        "{verb} {desc}.",
        "please {verb} {desc}.",
        "{verb} {desc} and keep a safe distance.",
        "your job is to {verb} {desc}.",
        "{verb} {desc} wherever they go.",
    ),
    "heldout": (
        "could you {verb} {desc}?",
        "i need you to {verb} {desc}.",
        "keep going and {verb} {desc} until they stop.",
    ),
}
PERSON_NOUNS: dict[str, tuple[str, ...]] = {
    "train": ("the person", "the pedestrian", "the one"),
    "heldout": ("the individual", "the human"),
}
WEARING: dict[str, tuple[str, ...]] = {"train": ("wearing", "in", "dressed in"), "heldout": ("who wears", "clad in")}
AMBIGUOUS: dict[str, tuple[str, ...]] = {
    "train": (
        "the first person you see",
        "the first person ahead of you",
        "the person you see first",
        "the first pedestrian in view",
    ),
    "heldout": ("whoever you spot first", "the first human that appears in front of you"),
}
HEADWEAR_PHRASE = {"cap": ("with a cap", "wearing a cap"), "hat": ("with a hat", "wearing a hat")}
BAG_PHRASE = {"backpack": ("with a backpack", "carrying a backpack"), "shoulder bag": ("with a shoulder bag",)}
EXTRA_ATTRIBUTES: tuple[str, ...] = ("headwear", "bag", "build", "height")
BUILD_HEIGHT_WORD = {"slim": "slim", "broad": "broad-shouldered", "short": "short", "tall": "tall"}

_TOKEN = re.compile(r"[a-z0-9]+(?:-[a-z0-9]+)*|[^\sa-z0-9]")


def tokenize(text: str) -> list[str]:
    """Lower-cases and splits into words (hyphenated words kept whole) and single punctuation marks."""
    return _TOKEN.findall(text.lower())


def _pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]


def _check_phrasing(phrasing: str) -> None:
    if phrasing not in PHRASINGS:
        raise ValueError(f"unknown phrasing set {phrasing!r}; expected one of {PHRASINGS}")


def clothing_phrase(attrs: dict[str, str], named: tuple[str, ...]) -> str:
    """``a red t-shirt and blue pants`` for the named clothing attributes (top/bottom colour and kind)."""
    bits = []
    for part in ("top", "bottom"):
        color, kind = f"{part}_color", f"{part}_kind"
        words = [attrs[n] for n in (color, kind) if n in named]
        if not words:
            continue
        if kind not in named:
            words.append("top" if part == "top" else "bottoms")
        bits.append(" ".join(words))
    if not bits:
        return ""
    first = bits[0]
    art = "an" if first[0] in "aeiou" else "a"
    text = f"{art} {first}"
    if len(bits) > 1:
        second = bits[1]
        plural = second.endswith(("pants", "shorts", "bottoms"))
        text += f" and {second}" if plural else f" and a {second}"
    return text


def describe(attrs: dict[str, str], named: tuple[str, ...], rng: np.random.Generator, phrasing: str) -> str:
    """A noun phrase naming exactly the attributes in ``named``."""
    _check_phrasing(phrasing)
    unknown = [n for n in named if n not in ATTRIBUTES]
    if unknown:
        raise ValueError(f"unknown attribute names {unknown}; expected names of schema.ATTRIBUTES")
    noun = _pick(rng, PERSON_NOUNS[phrasing])
    adjectives = [
        BUILD_HEIGHT_WORD[attrs[n]] for n in ("height", "build") if n in named and attrs[n] in BUILD_HEIGHT_WORD
    ]
    if adjectives and noun != "the one":
        noun = noun.replace("the ", "the " + " ".join(adjectives) + " ", 1)
    elif adjectives:
        noun = "the " + " ".join(adjectives) + " person"
    parts = [noun]
    clothes = clothing_phrase(attrs, named)
    if clothes:
        parts.append(f"{_pick(rng, WEARING[phrasing])} {clothes}")
    if "headwear" in named and attrs["headwear"] in HEADWEAR_PHRASE:
        parts.append(_pick(rng, HEADWEAR_PHRASE[attrs["headwear"]]))
    if "bag" in named and attrs["bag"] in BAG_PHRASE:
        parts.append(_pick(rng, BAG_PHRASE[attrs["bag"]]))
    if len(parts) == 1 and not adjectives:
        raise ValueError(f"attributes {named} name nothing visible on {attrs}")
    return " ".join(parts)


def nameable(attrs: dict[str, str]) -> tuple[str, ...]:
    """The attributes that ``describe`` can put into words for this person (``none`` / ``average`` are not)."""
    out = ["top_color", "top_kind", "bottom_color", "bottom_kind"]
    out += [n for n in ("headwear", "bag") if attrs[n] != "none"]
    out += [n for n in ("build", "height") if attrs[n] in BUILD_HEIGHT_WORD]
    return tuple(out)


def choose_named(attrs: dict[str, str], rng: np.random.Generator) -> tuple[str, ...]:
    """Which attributes the instruction names: always some clothing, sometimes one extra attribute."""
    clothing = [("top_color", "top_kind", "bottom_color", "bottom_kind"), ("top_color", "bottom_color")]
    clothing += [("top_color", "top_kind"), ("top_color", "bottom_color", "bottom_kind")]
    named = list(clothing[int(rng.integers(len(clothing)))])
    extras = [n for n in nameable(attrs) if n in EXTRA_ATTRIBUTES]
    if extras and rng.random() < 0.5:
        named.append(extras[int(rng.integers(len(extras)))])
    return tuple(named)


def make_instruction(
    attrs: dict[str, str] | None, named: tuple[str, ...], rng: np.random.Generator, phrasing: str = "train"
) -> str:
    """A full instruction. ``attrs=None`` gives the ambiguity split's "first person you see" kind."""
    _check_phrasing(phrasing)
    verb = _pick(rng, VERBS)
    desc = _pick(rng, AMBIGUOUS[phrasing]) if attrs is None else describe(attrs, named, rng, phrasing)
    text = _pick(rng, TEMPLATES[phrasing]).format(verb=verb, desc=desc)
    return text[0].upper() + text[1:]


def is_first_seen(instruction: str) -> bool:
    """Whether an instruction names its target only as the first person seen (the ambiguity split's kind, either
    phrasing set), so that only the track, not the description, tells the target from look-alikes."""
    text = instruction.lower()
    return any(phrase in text for phrases in AMBIGUOUS.values() for phrase in phrases)


def instruction_vocabulary() -> set[str]:
    """Every token (``tokenize``) that ``make_instruction`` can emit, over both phrasing sets."""
    words: set[str] = set()
    pools = [VERBS, *TEMPLATES.values(), *PERSON_NOUNS.values(), *WEARING.values(), *AMBIGUOUS.values()]
    pools += [tuple(p) for v in HEADWEAR_PHRASE.values() for p in [v]] + [tuple(v) for v in BAG_PHRASE.values()]
    pools += [tuple(BUILD_HEIGHT_WORD.values()), ("a", "an", "and", "top", "bottoms", "person", "the")]
    for name in ("top_color", "top_kind", "bottom_color", "bottom_kind"):
        pools.append(ATTRIBUTES[name])
    for pool in pools:
        for phrase in pool:
            words.update(tokenize(phrase.replace("{verb}", "").replace("{desc}", "")))
    return words
