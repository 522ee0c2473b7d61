"""LeRobotDataset roots that are either complete or absent: schema checks, staging folders and publishing.

Every writer in this room builds its dataset under a hidden staging folder beside the final root and renames it into
place only after ``finalize()``. A crash leaves the staging folder (never the final root) behind, so a half-written
dataset can never look complete.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

INFO_FILE = Path("meta") / "info.json"


def read_features(root: Path) -> dict[str, dict]:
    """The ``features`` of the LeRobotDataset at ``root``; a clear error when it is not one."""
    info = Path(root) / INFO_FILE
    if not info.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobotDataset root: {info} is missing")
    try:
        return json.loads(info.read_text())["features"]
    except (json.JSONDecodeError, KeyError) as err:
        raise ValueError(f"{info} is corrupt (expected JSON with a 'features' entry): {err}") from err


def schema_mismatch(found: dict[str, dict], expected: dict[str, dict]) -> str | None:
    """A one-line description of the first difference between two feature dicts (dtype, shape), or None."""
    for key, spec in expected.items():
        if key not in found:
            return f"feature {key!r} is missing"
        got = found[key]
        if got.get("dtype") != spec["dtype"]:
            return f"feature {key!r} has dtype {got.get('dtype')!r}, expected {spec['dtype']!r}"
        if list(got.get("shape", ())) != list(spec["shape"]):
            return f"feature {key!r} has shape {tuple(got.get('shape', ()))}, expected {tuple(spec['shape'])}"
    default_keys = {"timestamp", "frame_index", "episode_index", "index", "task_index"}
    extra = sorted(set(found) - set(expected) - default_keys)
    if extra:
        return f"unexpected feature {extra[0]!r}"
    return None


def check_schema(root: Path, expected: dict[str, dict]) -> None:
    """Raises naming ``root`` and the field when the dataset at ``root`` does not have the ``expected`` features."""
    problem = schema_mismatch(read_features(root), expected)
    if problem:
        raise ValueError(f"dataset root {root} already exists with another schema: {problem}")


def prepare_output_root(root: Path, expected: dict[str, dict], overwrite: bool) -> Path:
    """Checks the final ``root`` and returns a fresh staging folder to build the dataset in.

    An existing root with another schema is always an error (it is never overwritten silently); one with the same
    schema is replaced only with ``overwrite``.
    """
    root = Path(root)
    if root.exists():
        if not (root / INFO_FILE).is_file():
            raise FileExistsError(f"output root {root} exists and is not a LeRobotDataset (no {INFO_FILE}); refusing")
        check_schema(root, expected)
        if not overwrite:
            raise FileExistsError(f"output root {root} already holds a dataset; pass --overwrite to replace it")
    staging = staging_path(root)
    if staging.exists():
        shutil.rmtree(staging)
    staging.parent.mkdir(parents=True, exist_ok=True)
    return staging


def staging_path(root: Path) -> Path:
    """The hidden folder beside ``root`` where its dataset is built before publishing."""
    root = Path(root)
    return root.parent / f".{root.name}.partial"


def publish(staging: Path, root: Path) -> None:
    """Moves a finalized staging dataset onto ``root`` (replacing a previous one) with a rename."""
    staging, root = Path(staging), Path(root)
    if not (staging / INFO_FILE).is_file():
        raise FileNotFoundError(f"staging dataset {staging} is incomplete ({INFO_FILE} missing); not publishing")
    if root.exists():
        old = root.parent / f".{root.name}.old"
        if old.exists():
            shutil.rmtree(old)
        os.replace(root, old)
        os.replace(staging, root)
        shutil.rmtree(old)
    else:
        os.replace(staging, root)
