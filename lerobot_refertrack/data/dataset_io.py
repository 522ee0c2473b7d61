"""LeRobotDataset roots that are either complete or absent: schema checks, staging folders and publishing.

Every writer in this room builds its dataset under a hidden staging folder beside the final root and renames it into
place only after ``finalize()``. A crash leaves the staging folder (never the final root) behind, so a half-written
dataset can never look complete.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lerobot_refertrack import schema

INFO_FILE = Path("meta") / "info.json"
SVT_LOG_LEVEL = "2"  # SVT-AV1 (LeRobot's video encoder): warnings and errors only, not its per-episode banner


@contextmanager
def quiet_writer_logs() -> Iterator[None]:
    """While writing, our own tqdm bar is the progress shown: no per-episode ``datasets`` bars, no encoder banner.

    ``SVT_LOG`` is only set when the user has not set it.
    """
    import datasets

    os.environ.setdefault("SVT_LOG", SVT_LOG_LEVEL)
    was_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        if was_enabled:
            datasets.enable_progress_bars()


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
        if "names" in spec and got.get("names") != spec["names"]:
            return f"feature {key!r} has names {_brief(got.get('names'))}, expected {_brief(spec['names'])}"
    default_keys = {"timestamp", "frame_index", "episode_index", "index", "task_index"}
    extra = sorted(set(found) - set(expected) - default_keys)
    if extra:
        return f"unexpected feature {extra[0]!r}"
    return None


def _brief(names: list[str] | None) -> str:
    """A feature's names, cut to the first and last three when long."""
    if not names or len(names) <= 6:
        return repr(names)
    return f"[{', '.join(map(repr, names[:3]))}, ..., {', '.join(map(repr, names[-3:]))}]"


def num_slots_of(features: dict[str, dict], root: Path) -> int:
    """K of a dataset in the refertrack schema, from its flat catalog ``(4K,)``; errors name ``root``."""
    spec = features.get(schema.CATALOG_BOXES_KEY)
    if spec is None:
        raise ValueError(f"dataset {root} lacks feature {schema.CATALOG_BOXES_KEY!r}: not a refertrack dataset")
    shape = tuple(spec.get("shape", ()))
    if len(shape) == 2 and shape[1] == 4:
        raise ValueError(
            f"dataset {root} stores {schema.CATALOG_BOXES_KEY} as 2-D {shape} (the schema before the flat catalog); "
            f"LeRobot's dataset tools cannot edit it: write it again with refertrack-collect / refertrack-referqa"
        )
    if len(shape) != 1 or shape[0] % 4 or shape[0] == 0:
        raise ValueError(f"dataset {root}: {schema.CATALOG_BOXES_KEY} has shape {shape}, expected (4K,) with K >= 1")
    return shape[0] // 4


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


def merge_lerobot_datasets(roots: list[Path], root: Path, repo_id: str, features: dict[str, dict]) -> None:
    """Merges finished datasets into ``root`` with LeRobot's ``aggregate_datasets``, staged and then renamed."""
    from lerobot.datasets.aggregate import aggregate_datasets

    if not roots:
        raise ValueError(f"nothing to merge into {root}: no source datasets")
    for r in roots:
        check_schema(Path(r), features)
    staging = prepare_output_root(Path(root), features, overwrite=True)
    aggregate_datasets(
        repo_ids=[f"{repo_id}_src{i}" for i in range(len(roots))],
        aggr_repo_id=repo_id,
        roots=[Path(r) for r in roots],
        aggr_root=staging,
    )
    publish(staging, Path(root))
