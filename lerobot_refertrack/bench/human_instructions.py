"""The human-written instruction set (``human_instructions.json``): what ``refertrack-bench eval --instructions
human`` gives the methods instead of the generator's phrasing.

Each line is filled from the episode's target (``SimState.target.attributes``) and the attributes its generated
instruction names (``EpisodeSpec.named_attributes``, so the human line names the same ones, in everyday words); the
line and the words are drawn per episode seed, so a run is reproducible.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np

HUMAN_STREAM = 29  # rng stream of the draw: rng(episode seed, HUMAN_STREAM)


@lru_cache(maxsize=1)
def load_human_set() -> dict:
    """The packaged set: ``described`` and ``ambiguous`` lines, and the everyday ``words`` of each value."""
    data = json.loads(resources.files("lerobot_refertrack.bench").joinpath("human_instructions.json").read_text())
    for key in ("described", "ambiguous", "words"):
        if key not in data:
            raise ValueError(f"human_instructions.json lacks {key!r}")
    return data


def _word(value: str, rng: np.random.Generator) -> str:
    options = load_human_set()["words"].get(value, [value])
    return options[int(rng.integers(len(options)))]


def human_clothes(attrs: dict[str, str], named: tuple[str, ...], rng: np.random.Generator) -> str:
    """``a red jacket and grey trousers``: the named colours and kinds in everyday words."""
    bits = []
    for part, generic in (("top", "top"), ("bottom", "bottoms")):
        color, kind = f"{part}_color", f"{part}_kind"
        if color not in named and kind not in named:
            continue
        words = [_word(attrs[color], rng)] if color in named else []
        words.append(_word(attrs[kind] if kind in named else generic, rng))
        bits.append(" ".join(words))
    if not bits:
        raise ValueError(f"named attributes {named} name no clothing")
    plural = ("pants", "trousers", "shorts", "bottoms")
    text = bits[0] if bits[0].endswith(plural) else ("an " if bits[0][0] in "aeiou" else "a ") + bits[0]
    if len(bits) > 1:
        text += " and " + (bits[1] if bits[1].endswith(plural) else "a " + bits[1])
    return text


def human_instruction(attrs: dict[str, str] | None, named: tuple[str, ...], seed: int) -> str:
    """One human-written instruction for an episode (``attrs=None`` or nothing named: the AT kind)."""
    data = load_human_set()
    rng = np.random.default_rng([int(seed), HUMAN_STREAM])
    if attrs is None or not named:
        return data["ambiguous"][int(rng.integers(len(data["ambiguous"])))]
    line = data["described"][int(rng.integers(len(data["described"])))]
    adj = "".join(_word(attrs[n], rng) for n in ("height", "build") if n in named)
    extra = "".join(_word(attrs[n], rng) for n in ("headwear", "bag") if n in named and attrs[n] != "none")
    return line.format(clothes=human_clothes(attrs, named, rng), adj=adj, extra=extra)
