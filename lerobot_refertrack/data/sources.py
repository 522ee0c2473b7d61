"""Where Refer-QA people and backgrounds come from: a user's SYNTH-PEDES folder, or any object with this interface.

Accepted SYNTH-PEDES layout (PLIP, https://github.com/Zplusdragon/PLIP; the same layout ReferTrack's code reads)::

    <root>/synthpedes-dataset.json     (``synthpedes_dataset.json`` is accepted too, or ``--captions <file>``)
    <root>/Part1/ ... <root>/Part11/   person crops, referenced by ``file_path`` relative to <root>
    <root>/backgrounds/**.jpg|png      scene images (not part of SYNTH-PEDES: bring your own, or ``--backgrounds``)

The annotation file is a JSON list; each entry is an object with ``file_path`` (str, relative to <root>), ``id``
(int, the person identity; the entry index when absent) and ``captions`` (a non-empty list of str; when it is empty
or absent, ``prompt_caption`` is used instead). Other keys are ignored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.data.captions import normalize_caption

ANNOTATION_NAMES = ("synthpedes-dataset.json", "synthpedes_dataset.json")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


@dataclass
class PersonCrop:
    rgb: np.ndarray  # (h, w, 3) uint8
    mask: np.ndarray | None  # (h, w) bool: the person's pixels; None means the whole rectangle
    caption: str  # a noun phrase describing the person
    attributes: np.ndarray  # (A,) int64 attribute ids (schema.ATTRIBUTES order), -1 when unknown


class PersonSource(Protocol):
    """What the Refer-QA composer needs: indexed people with identities, and indexed backgrounds."""

    num_persons: int
    num_backgrounds: int

    def identity(self, index: int) -> int: ...

    def person(self, index: int, rng: np.random.Generator) -> PersonCrop: ...

    def background(self, index: int, rng: np.random.Generator) -> np.ndarray: ...  # (h, w, 3) uint8


def read_rgb(path: Path) -> np.ndarray:
    """An image file as (h, w, 3) uint8 RGB; a clear error naming the path when it is missing or corrupt."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"image {path} does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image {path} is corrupt or not an image (cv2 could not decode it)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class SynthPedesSource:
    """People (with captions) and backgrounds from a folder in the SYNTH-PEDES layout (module docstring)."""

    def __init__(self, root: str | Path, captions: str | Path | None = None, backgrounds: str | Path | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"SYNTH-PEDES root {self.root} does not exist or is not a folder")
        ann = (
            Path(captions)
            if captions
            else next((self.root / n for n in ANNOTATION_NAMES if (self.root / n).exists()), None)
        )
        if ann is None or not ann.is_file():
            raise FileNotFoundError(f"caption file missing: expected {ann or self.root / ANNOTATION_NAMES[0]}")
        try:
            entries = json.loads(ann.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"caption file {ann} is corrupt (not JSON): {err}") from err
        if not isinstance(entries, list) or not entries:
            raise ValueError(
                f"caption file {ann} must hold a non-empty JSON list of entries, got {type(entries).__name__}"
            )
        self.paths: list[Path] = []
        self.captions: list[list[str]] = []
        self.ids: list[int] = []
        for i, e in enumerate(entries):
            if not isinstance(e, dict) or not isinstance(e.get("file_path"), str):
                raise ValueError(f"caption file {ann}: entry {i} has no 'file_path' string")
            caps = e.get("captions") or e.get("prompt_caption")
            if not isinstance(caps, list) or not caps or not all(isinstance(c, str) and c.strip() for c in caps):
                raise ValueError(
                    f"caption file {ann}: entry {i} ({e['file_path']}) lacks non-empty 'captions' or 'prompt_caption'"
                )
            path = self.root / e["file_path"]
            if not path.is_file():
                raise FileNotFoundError(f"caption file {ann}: entry {i} names {path}, which does not exist")
            self.paths.append(path)
            self.captions.append([normalize_caption(c) for c in caps])
            self.ids.append(int(e.get("id", i)))
        bg_root = Path(backgrounds) if backgrounds else self.root / "backgrounds"
        if not bg_root.is_dir():
            raise FileNotFoundError(
                f"background folder {bg_root} does not exist (SYNTH-PEDES has none: bring your own)"
            )
        self.backgrounds = sorted(p for p in bg_root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.backgrounds:
            raise FileNotFoundError(f"background folder {bg_root} holds no {'/'.join(IMAGE_SUFFIXES)} images")
        self.num_persons = len(self.paths)
        self.num_backgrounds = len(self.backgrounds)

    def identity(self, index: int) -> int:
        return self.ids[index]

    def person(self, index: int, rng: np.random.Generator) -> PersonCrop:
        caps = self.captions[index]
        return PersonCrop(
            rgb=read_rgb(self.paths[index]),
            mask=None,
            caption=caps[int(rng.integers(len(caps)))],
            attributes=np.full(len(schema.ATTRIBUTE_NAMES), -1, dtype=np.int64),
        )

    def background(self, index: int, rng: np.random.Generator) -> np.ndarray:
        return read_rgb(self.backgrounds[index])
