"""LeRobot 0.6's delta-window row queries, read through single-column views (a backport of upstream's fix).

LeRobot 0.6.1's ``DatasetReader`` reads every delta-window key of a training row as ``hf_dataset[key][rows]``. With
the reader's custom transform set, ``datasets`` >= 4.4 builds a ``Column`` for that (two deep copies of the whole
``Features``) and formats *every* column of the queried rows to return one. It also reads the video timestamps as
``hf_dataset[rows]["timestamp"]``, all columns again. For the tiny ReferTrack's 8-frame window over our 14 columns
that was 68% of a row's load time, more than decoding its 8 video frames (README, training speed).

Upstream LeRobot fixed this after 0.6.1 (huggingface/lerobot#2895: cached ``select_columns`` views, which fetch and
transform only the queried column). :func:`install` replaces the two methods of 0.6.x's reader with the same reads; on
any other LeRobot version it does nothing. The values are the same tensors
(``tests/data/test_row_queries.py`` compares every key of real rows with the original methods). It runs when
``lerobot_refertrack`` is imported, so ``lerobot-train`` with our plugin uses it, dataloader workers included (they are
forked from the patched process); ``REFERTRACK_ROW_QUERIES=lerobot`` keeps LeRobot's own reads.
"""

from __future__ import annotations

import os

import torch

ENV_SWITCH = "REFERTRACK_ROW_QUERIES"  # "columns" (the default) or "lerobot" (LeRobot 0.6's own reads)
PATCHED_VERSIONS = ("0.6.",)  # LeRobot versions whose DatasetReader has the slow reads
LEROBOT_READS: dict = {}  # LeRobot's own two methods, kept by install() (the tests compare against them)


def _column_view(reader, key: str):
    """A single-column view of ``reader.hf_dataset`` (same transform), cached until the dataset is reloaded or its
    transform is replaced (the view copies the format when it is made)."""
    views = reader.__dict__.setdefault("_refertrack_column_views", {})
    source = reader.hf_dataset
    transform = source.format["format_kwargs"].get("transform")
    cached = views.get(key)
    if cached is None or cached[0] is not source or cached[1] is not transform:
        cached = views[key] = (source, transform, source.select_columns(key))
    return cached[2]


def _relative(reader, indices: list[int]) -> list[int]:
    mapping = reader._absolute_to_relative_idx
    return indices if mapping is None else [mapping[i] for i in indices]


def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
    """0.6's ``DatasetReader._query_hf_dataset``: every non-video key's window, stacked (T, ...)."""
    return {
        key: torch.stack(_column_view(self, key)[_relative(self, rows)][key])
        for key, rows in query_indices.items()
        if key not in self._meta.video_keys
    }


def _get_query_timestamps(self, current_ts: float, query_indices: dict[str, list[int]] | None = None) -> dict:
    """0.6's ``DatasetReader._get_query_timestamps``: the timestamps to decode per video key."""
    out = {}
    for key in self._meta.video_keys:
        if query_indices is not None and key in query_indices:
            rows = _relative(self, query_indices[key])
            out[key] = torch.stack(_column_view(self, "timestamp")[rows]["timestamp"]).tolist()
        else:
            out[key] = [current_ts]
    return out


def install() -> bool:
    """Put the column-view reads on LeRobot 0.6.x's ``DatasetReader``; True if they are in place after the call."""
    import lerobot
    from lerobot.datasets import dataset_reader

    mode = os.environ.get(ENV_SWITCH, "columns")
    if mode not in ("columns", "lerobot"):
        raise ValueError(f"{ENV_SWITCH} must be 'columns' or 'lerobot', got {mode!r}")
    if mode == "lerobot" or not lerobot.__version__.startswith(PATCHED_VERSIONS):
        return False
    reader = dataset_reader.DatasetReader
    for name, ours in (("_query_hf_dataset", _query_hf_dataset), ("_get_query_timestamps", _get_query_timestamps)):
        LEROBOT_READS.setdefault(name, getattr(reader, name))
        setattr(reader, name, ours)
    return True
