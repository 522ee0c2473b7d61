"""``refertrack-cache-features``: encode every frame of a dataset once with the frozen encoders, for training.

Writes a cache dataset at ``--output``: the source LeRobotDataset without its video and with
``observation.feature_row``, plus ``features/`` (``policy/feature_cache.py`` describes the layout). Resumable: rerun
the same command after an interruption and it continues from the last saved batch. Train on it with::

    lerobot-train --config_path=configs/train_paper.json --dataset.root=OUTPUT --policy.feature_cache=OUTPUT/features

The policy config (``--config-path``'s ``policy`` section, or ``--policy-path``'s config.json, then ``--policy.FIELD=
VALUE`` overrides) decides the encoders, image size, grids and dtypes; training checks they match the cache's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.policy.configuration_refertrack import FEATURE_ROW_KEY, RefertrackConfig
from lerobot_refertrack.policy.feature_cache import (
    COARSE_FILE,
    FEATURES_DIR,
    FINE_FILE,
    META_FILE,
    cache_fingerprint,
)
from lerobot_refertrack.policy.vision import VisionTower, grid_pool, precision_context

# Columns a policy training on the cache never reads (track ids are for deployment; the attribute loss needs RoI
# features, which the cache excludes). Dropped: LeRobot's loader queries every windowed observation.* column H times
# per sample, and that query is most of a cached step (refertrack-bench cache). The state stays: state_input reads it.
UNUSED_WITH_CACHE = (schema.CATALOG_TRACK_ID_KEY, schema.TARGET_ATTRS_KEY)


@dataclasses.dataclass
class CacheConfig:
    dataset_root: str  # the source LeRobotDataset (frames as video or images)
    output: str  # the cache dataset's root (created)
    policy: RefertrackConfig  # decides encoders, image size, grids, dtypes
    repo_id: str = "local/refertrack_features"  # the cache dataset's repo id
    batch_size: int = 32  # frames encoded per call
    num_workers: int = 2  # frame-decoding DataLoader workers
    device: str = "cpu"  # torch device of the encoders
    video_backend: str = "pyav"  # LeRobot's video decoder for the source frames
    overwrite: bool = False  # delete an existing --output first


def _write_meta(features_dir: Path, meta: dict) -> None:
    tmp = features_dir / (META_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    tmp.replace(features_dir / META_FILE)


def _copy_without_frames(src, out: Path, repo_id: str) -> None:
    """The source dataset minus its frames and UNUSED_WITH_CACHE, plus the feature-row column (LeRobot's own
    modify_features)."""
    from lerobot.datasets.dataset_tools import modify_features

    n = src.meta.total_frames
    staging = out.with_name(out.name + ".copying")
    if staging.exists():
        shutil.rmtree(staging)
    modify_features(
        src,
        add_features={FEATURE_ROW_KEY: (np.arange(n, dtype=np.int64), {"dtype": "int64", "shape": [1], "names": None})},
        remove_features=[k for k in (schema.IMAGE_KEY, *UNUSED_WITH_CACHE) if k in src.meta.features],
        output_dir=staging,
        repo_id=repo_id,
    )
    staging.rename(out)


def cache_features(cc: CacheConfig) -> dict:
    """Builds or resumes the cache; returns a summary (frames, shapes, seconds)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg = cc.policy
    if cfg.vision_backbone != "hf" or not cfg.freeze_vision_encoders:
        raise ValueError(
            "refertrack-cache-features needs frozen pretrained-class encoders: vision_backbone='hf' and "
            f"freeze_vision_encoders=true, got {cfg.vision_backbone!r} / {cfg.freeze_vision_encoders}"
        )
    if not (cfg.siglip_name_or_path and cfg.dino_name_or_path):
        raise ValueError(
            "refertrack-cache-features needs the encoders by id or path (siglip_name_or_path, dino_name_or_path): "
            "encoders built from configs get new random weights in every build, so no later policy would match"
        )
    src_root, out = Path(cc.dataset_root), Path(cc.output)
    if not (src_root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"--dataset-root {src_root} is not a LeRobotDataset (no meta/info.json)")
    src = LeRobotDataset("local/source", root=src_root, video_backend=cc.video_backend)
    if schema.IMAGE_KEY not in src.meta.features:
        raise ValueError(f"{src_root} has no {schema.IMAGE_KEY!r} frames to encode")
    features_dir = out / FEATURES_DIR
    fp = cache_fingerprint(cfg)
    if out.exists() and cc.overwrite:
        shutil.rmtree(out)
    if out.exists() and not (features_dir / META_FILE).is_file():
        raise FileExistsError(f"--output {out} exists and is not a feature cache: pass --overwrite or another path")
    n = src.meta.total_frames
    if not out.exists():
        _copy_without_frames(src, out, cc.repo_id)
        features_dir.mkdir()
        meta = {"source": str(src_root.resolve()), "num_frames": n, "done": 0, "fingerprint": fp}
        _write_meta(features_dir, meta)
    meta = json.loads((features_dir / META_FILE).read_text())
    if meta["fingerprint"] != fp or meta["num_frames"] != n:
        raise ValueError(
            f"{out} is a cache of other settings or another dataset ({meta['num_frames']} frames, "
            f"{meta['fingerprint']}): pass --overwrite to rebuild it"
        )

    device = torch.device(cc.device)
    vision = VisionTower(cfg, d_model=8).to(device).eval()  # the projector is not used: pooled features are cached
    c = vision.encoder.out_dim
    f, g = cfg.fine_grid**2, cfg.coarse_grid**2
    mode = "r+" if (features_dir / FINE_FILE).is_file() else "w+"
    fine = np.lib.format.open_memmap(features_dir / FINE_FILE, mode=mode, dtype=np.float32, shape=(n, f, c))
    coarse = np.lib.format.open_memmap(features_dir / COARSE_FILE, mode=mode, dtype=np.float32, shape=(n, g, c))

    start, t0 = meta["done"], time.perf_counter()
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(src, range(start, n)),
        batch_size=cc.batch_size,
        num_workers=cc.num_workers,
        shuffle=False,
    )
    row = start
    with tqdm(total=n, initial=start, desc="caching features", unit="frame") as bar, torch.no_grad():
        for item in loader:
            frames = item[schema.IMAGE_KEY].to(device)  # (N, 3, h, w) in [0, 1]
            with precision_context(cfg.dtype, device):
                fmap = vision.encode(frames)  # (N, C, g, g)
                fine_b, coarse_b = grid_pool(fmap, cfg.fine_grid), grid_pool(fmap, cfg.coarse_grid)
            k = frames.shape[0]
            fine[row : row + k] = fine_b.float().cpu().numpy()
            coarse[row : row + k] = coarse_b.float().cpu().numpy()
            row += k
            fine.flush()
            coarse.flush()
            meta["done"] = row
            _write_meta(features_dir, meta)
            bar.update(k)
    return {
        "output": str(out),
        "features": str(features_dir),
        "num_frames": n,
        "encoded_now": n - start,
        "fine": [n, f, c],
        "coarse": [n, g, c],
        "seconds": round(time.perf_counter() - t0, 2),
    }


def _value(text: str):
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return text
    return tuple(value) if isinstance(value, list) else value


def policy_config(config_path: str | None, policy_path: str | None, overrides: list[str]) -> RefertrackConfig:
    """The policy config of a train config file or a checkpoint, with ``--policy.FIELD=VALUE`` overrides."""
    from lerobot.configs import PreTrainedConfig

    if config_path and policy_path:
        raise ValueError("give --config-path or --policy-path, not both")
    fields: dict = {}
    for item in overrides:
        key, sep, val = item.partition("=")
        if not key.startswith("--policy.") or not sep:
            raise ValueError(f"unknown argument {item!r}: expected --policy.FIELD=VALUE")
        fields[key.removeprefix("--policy.")] = _value(val)
    names = {f.name for f in dataclasses.fields(RefertrackConfig)}
    bad = sorted(set(fields) - names)
    if bad:
        raise ValueError(f"--policy.{bad[0]} is not a RefertrackConfig field")
    if policy_path:
        cfg = PreTrainedConfig.from_pretrained(policy_path)
        if not isinstance(cfg, RefertrackConfig):
            raise ValueError(f"{policy_path} holds a {type(cfg).__name__}, not a refertrack policy")
        return dataclasses.replace(cfg, **fields) if fields else cfg
    base: dict = {}
    if config_path:
        base = dict(json.loads(Path(config_path).read_text()).get("policy", {}))
        base.pop("type", None)
        base = {k: tuple(v) if isinstance(v, list) else v for k, v in base.items()}
    return RefertrackConfig(**{**base, **fields})


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="refertrack-cache-features", description=__doc__.split("\n")[0])
    p.add_argument("--dataset-root", required=True, help="source LeRobotDataset root")
    p.add_argument("--output", required=True, help="cache dataset root to create (or resume)")
    p.add_argument("--config-path", help="a lerobot-train config file (its 'policy' section)")
    p.add_argument("--policy-path", help="a checkpoint folder whose config.json gives the policy config")
    p.add_argument("--batch-size", type=int, default=CacheConfig.batch_size)
    p.add_argument("--num-workers", type=int, default=CacheConfig.num_workers)
    p.add_argument("--device", default=CacheConfig.device)
    p.add_argument("--video-backend", default=CacheConfig.video_backend)
    p.add_argument("--repo-id", default=CacheConfig.repo_id)
    p.add_argument("--overwrite", action="store_true")
    a, rest = p.parse_known_args(argv)
    if a.batch_size < 1 or a.num_workers < 0:
        p.error(f"--batch-size must be >= 1 and --num-workers >= 0, got {a.batch_size} / {a.num_workers}")
    try:
        cfg = policy_config(a.config_path, a.policy_path, rest)
    except (ValueError, TypeError) as e:
        p.error(str(e))
    cc = CacheConfig(a.dataset_root, a.output, cfg, a.repo_id, a.batch_size, a.num_workers, a.device)
    summary = cache_features(dataclasses.replace(cc, video_backend=a.video_backend, overwrite=a.overwrite))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
