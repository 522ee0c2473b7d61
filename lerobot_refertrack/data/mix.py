"""``refertrack-mix``: one LeRobotDataset mixing navigation and Refer-QA frames at a ratio, for ``lerobot-train``.

LeRobot 0.6.1's ``make_dataset`` refuses several datasets (``MultiLeRobotDataset`` "isn't supported for now"), and
its trainer samples frames uniformly. So the co-training mix is a dataset: every navigation episode, plus Refer-QA
episodes drawn (seeded; with replacement only when there are too few) until the QA frames are ``qa_per_nav`` times
the navigation frames (1.0 = the paper's 1:1). Whole passes over the QA dataset are merged as it is; only a partial
pass is re-written into a staging dataset. All of it is merged with LeRobot's ``aggregate_datasets`` into
``--output`` (published only when complete). Several ``--qa`` roots (say, the paper's recipe and alike crowds) are
merged into one QA pool first, so each is drawn in proportion to its frames::

    refertrack-mix --nav outputs/datasets/evt_nav --qa outputs/datasets/referqa --output outputs/datasets/mix
    lerobot-train --policy.type=refertrack --dataset.repo_id=local/mix --dataset.root=outputs/datasets/mix ...
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.data.dataset_io import (
    merge_lerobot_datasets,
    num_slots_of,
    quiet_writer_logs,
    read_features,
    schema_mismatch,
    staging_path,
)


@dataclass
class MixConfig:
    nav: str  # navigation dataset root (refertrack-collect)
    qa: str | list[str]  # Refer-QA dataset root(s) (refertrack-referqa); several are pooled
    output: str  # mixed dataset root
    qa_per_nav: float = 1.0  # QA frames per navigation frame (the paper mixes 1:1)
    seed: int = 0  # seed of the QA episode draw
    repo_id: str = "local/refertrack_mix"  # LeRobot repo id written into the metadata
    overwrite: bool = False  # replace an existing mixed dataset with the same schema

    def __post_init__(self) -> None:
        self.qa = [self.qa] if isinstance(self.qa, str) else list(self.qa)
        if not self.qa:
            raise ValueError("qa must name at least one Refer-QA dataset root")
        if not self.qa_per_nav > 0:
            raise ValueError(f"qa_per_nav must be > 0, got {self.qa_per_nav}")


def schema_of(root: Path) -> tuple[int, int]:
    """(K, image size) of a dataset written in ``schema.dataset_features`` layout; errors name the root."""
    feats = read_features(root)
    if schema.IMAGE_KEY not in feats:
        raise ValueError(f"dataset {root} lacks feature {schema.IMAGE_KEY!r}: not a refertrack dataset")
    k = num_slots_of(feats, root)
    size = int(feats[schema.IMAGE_KEY]["shape"][0])
    problem = schema_mismatch(feats, schema.dataset_features(k, size))
    if problem:
        old = schema.FREE_SPACE_KEY not in feats or schema.TVBI_BOX_KEY not in feats
        hint = " (collected before the free-space or TVBI-box label: collect it again with the same command)"
        hint = hint if old else ""
        raise ValueError(f"dataset {root} does not follow the refertrack schema: {problem}{hint}")
    return k, size


def draw_episodes(lengths: np.ndarray, frames_needed: int, rng: np.random.Generator) -> list[int]:
    """Episode indices whose lengths sum to about ``frames_needed``: a permutation, repeated when too short."""
    if frames_needed <= 0:
        return []
    picks: list[int] = []
    total = 0
    while total < frames_needed:
        for i in rng.permutation(len(lengths)):
            picks.append(int(i))
            total += int(lengths[i])
            if total >= frames_needed:
                break
    return picks


@quiet_writer_logs()
def copy_episodes(src_root: Path, episodes: list[int], dst_root: Path, repo_id: str) -> None:
    """Re-writes ``episodes`` of the dataset at ``src_root`` (in that order, repeats allowed) into a new dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(f"{repo_id}_src", root=src_root)
    feats = {k: v for k, v in src.meta.features.items() if k in schema.dataset_features(1, 16)}
    dst = LeRobotDataset.create(repo_id, src.meta.fps, feats, root=dst_root, use_videos=True)
    starts = np.asarray(src.meta.episodes["dataset_from_index"])
    ends = np.asarray(src.meta.episodes["dataset_to_index"])
    for ep in tqdm(episodes, desc="copy QA episodes", unit="ep"):
        for idx in range(int(starts[ep]), int(ends[ep])):
            item = src[idx]
            frame = {}
            for key, spec in feats.items():
                v = item[key].numpy()
                if spec["dtype"] in ("video", "image"):
                    v = (np.clip(v.transpose(1, 2, 0), 0.0, 1.0) * 255.0).round().astype(np.uint8)  # CHW [0,1] -> HWC
                frame[key] = v.reshape(spec["shape"]).astype(
                    spec["dtype"] if spec["dtype"] not in ("video", "image") else np.uint8
                )
            frame[schema.TASK_KEY] = item["task"]
            dst.add_frame(frame)
        dst.save_episode()
    dst.finalize()


def mix(config: MixConfig) -> dict:
    """Builds the mixed dataset (module docstring); returns a summary with the achieved ratio."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    nav, out = Path(config.nav), Path(config.output)
    qa_roots = [Path(q) for q in config.qa]
    for name, root in [("nav", nav)] + [("qa", q) for q in qa_roots]:
        if not root.is_dir():
            raise FileNotFoundError(f"--{name} dataset root {root} does not exist")
    k_nav, s_nav = schema_of(nav)
    for q in qa_roots:
        k_qa, s_qa = schema_of(q)
        if (k_nav, s_nav) != (k_qa, s_qa):
            raise ValueError(
                f"nav {nav} has K={k_nav}, image {s_nav}; qa {q} has K={k_qa}, image {s_qa}: they must match"
            )
    features = schema.dataset_features(k_nav, s_nav)
    if out.exists() and not config.overwrite:
        raise FileExistsError(f"output root {out} already exists; pass --overwrite to replace it")
    qa_pool = staging_path(out.parent / f"{out.name}_qa_pool")  # several QA roots, merged (files copied)
    qa_draw = staging_path(out.parent / f"{out.name}_qa_draw")
    for stale in (qa_pool, qa_draw):
        if stale.exists():
            shutil.rmtree(stale)
    try:
        qa = qa_roots[0]
        if len(qa_roots) > 1:
            merge_lerobot_datasets(qa_roots, qa_pool, f"{config.repo_id}_qa_pool", features)
            qa = qa_pool
        nav_meta = LeRobotDatasetMetadata(f"{config.repo_id}_nav", root=nav)
        qa_meta = LeRobotDatasetMetadata(f"{config.repo_id}_qa", root=qa)
        lengths = np.asarray(qa_meta.episodes["length"])
        needed = int(round(config.qa_per_nav * nav_meta.total_frames))
        picks = draw_episodes(lengths, needed, np.random.default_rng(config.seed))
        # The draw is whole passes over the QA episodes, then part of one: whole passes are merged as the QA dataset
        # itself (files copied, nothing re-encoded); only the partial pass is re-written.
        full_passes = len(picks) // len(lengths)
        rest = picks[full_passes * len(lengths) :]
        sources = [nav] + [qa] * full_passes
        if rest:
            copy_episodes(qa, rest, qa_draw, f"{config.repo_id}_qa_draw")
            sources.append(qa_draw)
        merge_lerobot_datasets(sources, out, config.repo_id, features)
    finally:
        shutil.rmtree(qa_draw, ignore_errors=True)
        shutil.rmtree(qa_pool, ignore_errors=True)
    qa_frames = int(lengths[picks].sum())
    summary = {
        "nav_frames": int(nav_meta.total_frames),
        "qa_frames": qa_frames,
        "qa_per_nav": qa_frames / max(int(nav_meta.total_frames), 1),
        "qa_episodes_drawn": len(picks),
        "qa_episodes_available": int(qa_meta.total_episodes),
        "qa_repeated": len(picks) > len(set(picks)),
        "qa_roots": [str(q) for q in qa_roots],
    }
    (out / "meta" / "mix_summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="refertrack-mix", description=__doc__.split("\n")[0])
    p.add_argument("--nav", required=True, help="navigation dataset root")
    p.add_argument("--qa", required=True, nargs="+", help="Refer-QA dataset root(s); several are pooled")
    p.add_argument("--output", required=True, help="mixed dataset root")
    p.add_argument("--qa_per_nav", type=float, default=1.0, help="QA frames per navigation frame (1.0 = 1:1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repo_id", default=MixConfig.repo_id)
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)
    config = checked(p, lambda: MixConfig(a.nav, a.qa, a.output, a.qa_per_nav, a.seed, a.repo_id, a.overwrite))
    for name, root in [("nav", a.nav)] + [("qa", q) for q in a.qa]:  # the inputs, checked before anything is written
        if not Path(root).is_dir():
            p.error(f"--{name} dataset root {root} does not exist")
        checked(p, lambda root=root: schema_of(Path(root)))
    if Path(a.output).exists() and not a.overwrite:
        p.error(f"--output {a.output} already exists; pass --overwrite to replace it")
    summary = mix(config)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
