"""The tokenizer: the LLM's own (real) or an offline word-level one (tiny), plus ReferTrack's special tokens.

The special tokens are added in one fixed order (``special_tokens``), so the policy and the processor derive identical
ids from the same config. The tiny tokenizer is fully determined by its word list, which the config carries
(``RefertrackConfig.tiny_vocab`` is filled from ``data/tiny_vocab.txt``), so a checkpoint reloads it offline.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import torch

from lerobot_refertrack import schema

CAT_OPEN, CAT_CLOSE = "<cat>", "</cat>"
VIS_OPEN, VIS_CLOSE = "<vis>", "</vis>"
REFER_OPEN, REFER_CLOSE = "<reasoning_refer>", "</reasoning_refer>"
ACT = "<act>"
UNK, PAD = "[UNK]", "[PAD]"


def slot_token(k: int) -> str:
    return f"<ped_{k}>"


def special_tokens(num_slots: int) -> list[str]:
    """The fixed order: <ped_0>..<ped_{K-1}>, <NO_EXIST>, then the structure tokens."""
    return [slot_token(k) for k in range(num_slots)] + [
        schema.NO_EXIST_TOKEN,
        CAT_OPEN,
        CAT_CLOSE,
        VIS_OPEN,
        VIS_CLOSE,
        REFER_OPEN,
        REFER_CLOSE,
        ACT,
    ]


def default_tiny_vocab() -> list[str]:
    """The packaged word list (deduplicated, order kept)."""
    text = resources.files("lerobot_refertrack.policy").joinpath("data/tiny_vocab.txt").read_text()
    words = [w.strip() for w in text.splitlines() if w.strip() and not w.startswith("#")]
    return list(dict.fromkeys(words))


def _tiny_tokenizer(vocab: tuple[str, ...]):
    from tokenizers import Tokenizer, normalizers, pre_tokenizers
    from tokenizers.models import WordLevel
    from transformers import PreTrainedTokenizerFast

    words = [PAD, UNK] + [w for w in vocab if w not in (PAD, UNK)]
    tok = Tokenizer(WordLevel({w: i for i, w in enumerate(words)}, unk_token=UNK))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return PreTrainedTokenizerFast(tokenizer_object=tok, unk_token=UNK, pad_token=PAD)


@lru_cache(maxsize=8)
def _build(name: str, vocab: tuple[str, ...], num_slots: int):
    if name:
        from transformers import AutoTokenizer

        tok = AutoTokenizer.from_pretrained(name)
    else:
        tok = _tiny_tokenizer(vocab)
    tok.add_special_tokens({"additional_special_tokens": special_tokens(num_slots)}, replace_extra_special_tokens=False)
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token if tok.eos_token is not None else UNK
    tok.padding_side = "left"
    return tok


def build_tokenizer(name: str, vocab: list[str] | tuple[str, ...], num_slots: int):
    """``name`` = id or dir of a real tokenizer; empty = the word-level tokenizer of ``vocab``. Cached per arguments."""
    return _build(name, tuple(vocab), num_slots)


def special_token_ids(tokenizer, num_slots: int) -> dict[str, int]:
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in special_tokens(num_slots)}
    unk = tokenizer.unk_token_id
    missing = [t for t, i in ids.items() if i is None or (unk is not None and i == unk)]
    if missing:
        raise ValueError(f"tokenizer lacks the special tokens {missing}")
    return ids


def encode_instructions(tokenizer, texts: list[str], max_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Left-padded ids (B, max_tokens) int64 and mask (B, max_tokens) int64. Too long -> ValueError."""
    if isinstance(texts, str):
        texts = [texts]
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
