"""The tokenizer: the LLM's own (real) or an offline word-level one (tiny), plus ReferTrack's special tokens.

The special tokens are added in one fixed order (``special_tokens``), so the policy and the processor derive identical
ids from the same config. Two vocabularies (``RefertrackConfig.token_vocabulary``):
- ``"reference"`` (paper preset): the released checkpoint's 27 = K + 7 tokens, ``<obj_1>`` .. ``<obj_K>`` (1-based),
  ``<NO_EXIST>``, ``<cat>``, ``</cat>``, ``<vis>``, ``</vis>``, ``<reasoning_refer>``, ``</reasoning_refer>``; there is
  no ``<act>`` token (the policy's ``act_token`` is a parameter). On Qwen3's 151669 tokens: ids 151669-151695.
- ``"ours"`` (tiny preset): ``<ped_0>`` .. ``<ped_{K-1}>`` (0-based), ``<NO_EXIST>``, the six markers, then ``<act>``.

The tiny tokenizer is fully determined by its word list, which the config carries (``RefertrackConfig.tiny_vocab``
is filled from ``data/tiny_vocab.txt``), so a checkpoint reloads it offline.
"""

from __future__ import annotations

import logging
import re
from functools import lru_cache
from importlib import resources

import torch
from tokenizers.models import WordLevel

from lerobot_refertrack import schema

CAT_OPEN, CAT_CLOSE = "<cat>", "</cat>"
VIS_OPEN, VIS_CLOSE = "<vis>", "</vis>"
REFER_OPEN, REFER_CLOSE = "<reasoning_refer>", "</reasoning_refer>"
ACT = "<act>"
UNK, PAD = "[UNK]", "[PAD]"
logger = logging.getLogger(__name__)


VOCABULARIES = ("reference", "ours")


def slot_token(k: int, vocabulary: str = "ours") -> str:
    """The token of catalog slot ``k`` (0-based index): ``<obj_{k+1}>`` (reference) or ``<ped_{k}>`` (ours)."""
    if vocabulary not in VOCABULARIES:
        raise ValueError(f"vocabulary must be one of {list(VOCABULARIES)}, got {vocabulary!r}")
    return f"<obj_{k + 1}>" if vocabulary == "reference" else f"<ped_{k}>"


def special_tokens(num_slots: int, vocabulary: str = "ours") -> list[str]:
    """The fixed order: the K slot tokens, <NO_EXIST>, the six structure tokens, then <act> (ours only)."""
    tokens = [slot_token(k, vocabulary) for k in range(num_slots)] + [
        schema.NO_EXIST_TOKEN,
        CAT_OPEN,
        CAT_CLOSE,
        VIS_OPEN,
        VIS_CLOSE,
        REFER_OPEN,
        REFER_CLOSE,
    ]
    return tokens if vocabulary == "reference" else tokens + [ACT]


def default_tiny_vocab() -> list[str]:
    """The packaged word list (deduplicated, order kept)."""
    text = resources.files("lerobot_refertrack.policy").joinpath("data/tiny_vocab.txt").read_text()
    words = [w.strip() for w in text.splitlines() if w.strip() and not w.startswith("#")]
    return list(dict.fromkeys(words))


def _tiny_tokenizer(vocab: tuple[str, ...]):
    from tokenizers import Tokenizer, normalizers, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = [PAD, UNK] + [w for w in vocab if w not in (PAD, UNK)]
    tok = Tokenizer(WordLevel({w: i for i, w in enumerate(words)}, unk_token=UNK))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return PreTrainedTokenizerFast(tokenizer_object=tok, unk_token=UNK, pad_token=PAD)


@lru_cache(maxsize=8)
def _build(name: str, vocab: tuple[str, ...], num_slots: int, vocabulary: str):
    if name:
        from transformers import AutoTokenizer

        tok = AutoTokenizer.from_pretrained(name)
    else:
        tok = _tiny_tokenizer(vocab)
    tok.add_special_tokens(
        {"additional_special_tokens": special_tokens(num_slots, vocabulary)}, replace_extra_special_tokens=False
    )
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token if tok.eos_token is not None else UNK
    tok.padding_side = "left"
    return tok


def build_tokenizer(name: str, vocab: list[str] | tuple[str, ...], num_slots: int, vocabulary: str = "ours"):
    """``name`` = id or dir of a real tokenizer; empty = the word-level tokenizer of ``vocab``. Cached per arguments."""
    if vocabulary not in VOCABULARIES:
        raise ValueError(f"vocabulary must be one of {list(VOCABULARIES)}, got {vocabulary!r}")
    return _build(name, tuple(vocab), num_slots, vocabulary)


def special_token_ids(tokenizer, num_slots: int, vocabulary: str = "ours") -> dict[str, int]:
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in special_tokens(num_slots, vocabulary)}
    unk = tokenizer.unk_token_id
    missing = [t for t, i in ids.items() if i is None or (unk is not None and i == unk)]
    if missing:
        raise ValueError(f"tokenizer lacks the special tokens {missing}")
    return ids


def encode_instructions(tokenizer, texts: list[str], max_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Left-padded ids (B, max_tokens) int64 and mask (B, max_tokens) int64. Too long -> ValueError."""
    if isinstance(texts, str):
        texts = [texts]
    texts = canonical_instructions(tokenizer, list(texts))  # the tiny tokenizer: everyday words onto its vocabulary
    out = tokenizer(list(texts), add_special_tokens=False)
    for text, ids in zip(texts, out["input_ids"]):
        if len(ids) > max_tokens:
            raise ValueError(
                f"instruction has {len(ids)} tokens, more than max_instruction_tokens={max_tokens}: {text!r}"
            )
    pad = tokenizer.pad_token_id
    ids_t = torch.full((len(texts), max_tokens), pad, dtype=torch.long)
    mask_t = torch.zeros((len(texts), max_tokens), dtype=torch.long)
    for b, ids in enumerate(out["input_ids"]):
        if ids:
            ids_t[b, max_tokens - len(ids) :] = torch.tensor(ids, dtype=torch.long)
            mask_t[b, max_tokens - len(ids) :] = 1
    return ids_t, mask_t


# -- unknown words of the word-level tokenizer ---------------------------------------------------------------------
_WORD = re.compile(r"[a-z0-9]+(?:['-][a-z0-9]+)*")
_INFLECTIONS = ("'s", "es", "s", "ing", "ed")  # suffixes tried, in order, when a word is not in the vocabulary


@lru_cache(maxsize=1)
def tiny_synonyms() -> tuple[tuple[re.Pattern, str], ...]:
    """The packaged ``data/tiny_synonyms.txt`` as (whole-word pattern, replacement), the longest phrase first."""
    text = resources.files("lerobot_refertrack.policy").joinpath("data/tiny_synonyms.txt").read_text()
    rules = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        if "->" not in line:
            raise ValueError(f"tiny_synonyms.txt line {n}: expected 'word -> replacement', got {line!r}")
        key, value = (part.strip().lower() for part in line.split("->", 1))
        rules.append((key, value))
    rules.sort(key=lambda r: -len(r[0]))
    return tuple((re.compile(rf"(?<![\w'-]){re.escape(k)}(?![\w'-])"), v) for k, v in rules)


def is_word_level(tokenizer) -> bool:
    """Whether ``tokenizer`` is the tiny word-level one (the only kind with unknown words)."""
    return isinstance(getattr(getattr(tokenizer, "backend_tokenizer", None), "model", None), WordLevel)


def canonical_text(text: str, vocab: set[str] | dict) -> tuple[str, list[str]]:
    """Lower-cased ``text`` with everyday words mapped onto the tiny vocabulary; returns it and the words still unknown.

    First the synonym phrases (``tiny_synonyms``: also words of the vocabulary that the instruction generator never
    writes, such as ``woman`` or ``grey``, whose embeddings would stay untrained), then, for a word still not in
    ``vocab``, a known word left after dropping one inflection (``'s``, ``es``, ``s``, ``ing``, ``ed``). No synonym is a
    word the generator writes (tested), so every generated instruction tokenizes exactly as before.
    """
    out = text.lower()
    for pattern, value in tiny_synonyms():
        out = pattern.sub(value, out)
    unknown: list[str] = []

    def fix(m: re.Match) -> str:
        word = m.group(0)
        parts = [p for p in re.split(r"(['-])", word) if p]
        if all(p in vocab or p in "'-" for p in parts):
            return word
        for suffix in _INFLECTIONS:
            stem = word[: -len(suffix)]
            if word.endswith(suffix) and len(stem) > 1 and stem in vocab:
                return stem
        unknown.extend(p for p in parts if p not in vocab and p not in "'-")
        return word

    return _WORD.sub(fix, out), unknown


_WARNED: set[str] = set()


def canonical_instructions(tokenizer, texts: list[str]) -> list[str]:
    """``texts`` through ``canonical_text`` when ``tokenizer`` is word-level (else unchanged). A word that stays
    unknown becomes ``[UNK]``; it is logged once per word, never silently."""
    if not is_word_level(tokenizer):
        return list(texts)
    vocab = tokenizer.get_vocab()
    out = []
    for text in texts:
        fixed, unknown = canonical_text(text, vocab)
        new = sorted(set(unknown) - _WARNED)
        if new:
            _WARNED.update(new)
            logger.warning("instruction words %s are not in the tiny vocabulary: each becomes %s (%r)", new, UNK, text)
        out.append(fixed)
    return out
