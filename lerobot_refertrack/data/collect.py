"""``refertrack-collect``: oracle-expert episodes from ``evt_track`` training seeds into a LeRobotDataset v3.

Episode ``i`` of a collection has a split drawn from the STT/DT/AT mix (the paper's 330:640:330 by default) and the
training seed ``seed_start + i``, both from the collection seed alone, so a collection is the same whatever the
number of workers. Worker processes simulate; the main process is the only writer. Only successful episodes are kept;
failed ones are counted, and written to a separate dataset with ``--keep_failed``.

Stop and resume: episodes are written in chunks of ``chunk_episodes``. Each chunk is its own LeRobotDataset, built in
a staging folder and renamed into ``<output>.parts/`` when complete, then marked done by ``chunk_XXXXX.json``. After
an interruption, the same command skips the done chunks and redoes the interrupted one. When every chunk is done,
they are merged (LeRobot's ``aggregate_datasets``) into ``<output>`` (and ``<output>_failed``), again through a
staging folder, so ``<output>`` exists only once it is complete.

``<output>/meta/collect_episodes.json`` lists each episode's outcome by ``episode_index`` (split, env seed, SR, TR,
end reason, length), to clean the dataset with ``lerobot-edit-dataset --operation.type delete_episodes``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.data.dataset_io import (
    merge_lerobot_datasets,
    prepare_output_root,
    publish,
    quiet_writer_logs,
    staging_path,
)
from lerobot_refertrack.data.episode import EpisodeJob, EpisodeRecord, EpisodeRunner, NoisyExpert
from lerobot_refertrack.expert.oracle import OracleConfig, parse_overrides
from lerobot_refertrack.perception.sim_detector import SimDetectorConfig

SPLITS = ("STT", "DT", "AT")
SPLIT_STREAM = 23  # rng stream id of the split draw: rng(seed, episode, SPLIT_STREAM)
OUTCOMES_FILE = Path("meta") / "collect_episodes.json"  # per-episode outcomes of a collected dataset


@dataclass
class CollectConfig:
    output: str = "outputs/datasets/evt_nav"  # final dataset root
    num_episodes: int = 100  # episodes attempted (kept + failed)
    mix: tuple[float, float, float] = (330.0, 640.0, 330.0)  # STT : DT : AT weights (the paper's sample counts)
    image_size: int = 384  # frame side (384 as the paper; 128 for CPU setups)
    num_slots: int = 20  # K catalog rows
    workers: int = 2  # simulating processes (1: simulate in the writer process)
    chunk_episodes: int = 20  # episodes per resumable chunk
    seed: int = 0  # collection seed: splits, catalog shuffles
    seed_start: int = 0  # first training seed of the env (episode i uses seed_start + i)
    max_episode_steps: int | None = None  # override of the env's 300-step cap (tests use short episodes)
    keep_failed: bool = False  # also write failed episodes, to <output>_failed
    keep: str = "success"  # which episodes go to <output>: "success" (expert data) or "all" (DAgger: every state)
    action_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)  # std of noise on the EXECUTED [vx, vy, wz]; labels
    # stay the expert's (0: the expert drives as it is)
    start_yaw_offset_deg: tuple[float, float] = (0.0, 0.0)  # variety: the robot starts turned this far (degrees,
    # either side) from facing the target, so that it is off-centre in the first frames (0, 0: as the val suites)
    start_distance_m: tuple[float, float] = (1.6, 2.6)  # variety: the robot starts this far behind the target
    # (metres; the val suites' range). Closer starts show the close-range frames where a policy that drove in too
    # near must still refer and back up, which the expert, holding 1.2 m, rarely shows
    policy_path: str | None = None  # DAgger: this checkpoint drives and the oracle labels (refertrack-dagger)
    expert_mix: float = 0.0  # DAgger's beta: the probability that a step executes the expert instead of the policy
    policy_device: str = "cpu"  # torch device of the driving checkpoint
    fps: int = 10  # dataset fps: the simulator's 10 Hz
    repo_id: str = "local/refertrack_evt_nav"  # LeRobot repo id written into the metadata
    overwrite: bool = False  # replace a finished <output> with the same schema
    detector: SimDetectorConfig = field(default_factory=SimDetectorConfig)  # the detector model (size set here)
    oracle: OracleConfig = field(default_factory=OracleConfig)  # the expert

    def __post_init__(self) -> None:
        if self.num_episodes < 1 or self.chunk_episodes < 1 or self.workers < 1:
            raise ValueError(
                f"num_episodes, chunk_episodes and workers must be >= 1, got "
                f"{self.num_episodes}, {self.chunk_episodes}, {self.workers}"
            )
        if len(self.mix) != 3 or any(not w >= 0 for w in self.mix) or not 0 < sum(self.mix) < float("inf"):
            raise ValueError(f"mix must be three non-negative STT:DT:AT weights with a positive sum, got {self.mix}")
        from lerobot_refertrack.sim.env import MIN_IMAGE_SIZE
        from lerobot_refertrack.sim.episodes import TRAIN_SEED_LIMIT, check_start_yaw_offset

        if self.image_size < MIN_IMAGE_SIZE:
            raise ValueError(f"image_size must be >= {MIN_IMAGE_SIZE} px, got {self.image_size}")
        if self.num_slots < 1:
            raise ValueError(f"num_slots must be >= 1, got {self.num_slots}")
        if self.seed < 0 or self.seed_start < 0 or self.seed_start + self.num_episodes > TRAIN_SEED_LIMIT:
            raise ValueError(
                f"seed must be >= 0 and the training seeds seed_start .. seed_start + num_episodes within "
                f"[0, {TRAIN_SEED_LIMIT}), got seed={self.seed}, seed_start={self.seed_start}"
            )
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.keep not in ("success", "all"):
            raise ValueError(f"keep must be 'success' or 'all', got {self.keep!r}")
        check_start_yaw_offset(self.start_yaw_offset_deg)
        from lerobot_refertrack.sim.metrics import MetricConfig

        d = tuple(self.start_distance_m)
        if len(d) != 2 or not MetricConfig().collision_distance_m < d[0] <= d[1]:
            raise ValueError(
                f"start_distance_m must be two metres LO <= HI with LO above the collision distance "
                f"{MetricConfig().collision_distance_m} m, got {self.start_distance_m}"
            )
        if len(self.action_noise) != 3 or any(not v >= 0 for v in self.action_noise):
            raise ValueError(f"action_noise must be three std >= 0 for [vx, vy, wz], got {self.action_noise}")
        if not 0.0 <= self.expert_mix <= 1.0:
            raise ValueError(f"expert_mix must be in [0, 1], got {self.expert_mix}")


def episode_jobs(config: CollectConfig) -> list[EpisodeJob]:
    """Every episode of the collection, from the config alone (independent of workers and chunking)."""
    p = np.asarray(config.mix, dtype=np.float64) / float(sum(config.mix))
    jobs = []
    for i in range(config.num_episodes):
        u = np.random.default_rng([config.seed, i, SPLIT_STREAM]).uniform()
        split = SPLITS[min(int(np.searchsorted(np.cumsum(p), u, side="right")), 2)]
        jobs.append(EpisodeJob(index=i, split=split, env_seed=config.seed_start + i, seed=config.seed))
    return jobs


# -- workers -----------------------------------------------------------------------------------------------------
_RUNNER: EpisodeRunner | None = None


def make_driver(config: CollectConfig):
    """Who executes the commands: the expert (None), the expert with noise, or a checkpoint (DAgger)."""
    if config.policy_path is not None:
        from lerobot_refertrack.data.dagger import PolicyDriver

        return PolicyDriver(config.policy_path, config.expert_mix, config.action_noise, config.policy_device)
    if any(v > 0 for v in config.action_noise):
        return NoisyExpert(tuple(config.action_noise))
    return None


def make_runner(config: CollectConfig) -> EpisodeRunner:
    return EpisodeRunner(
        config.image_size,
        config.num_slots,
        config.detector,
        config.oracle,
        config.max_episode_steps,
        driver=make_driver(config),
        start_yaw_offset_deg=config.start_yaw_offset_deg,
        start_distance_m=config.start_distance_m,
    )


def _init_worker(config: CollectConfig) -> None:
    global _RUNNER
    import torch

    torch.set_num_threads(1)
    _RUNNER = make_runner(config)


def _run_job(job: EpisodeJob) -> EpisodeRecord:
    assert _RUNNER is not None, "worker not initialized"
    return _RUNNER.run(job)


def run_jobs(jobs: list[EpisodeJob], config: CollectConfig) -> Iterator[EpisodeRecord]:
    """Episode records in job order, simulated by ``config.workers`` processes (in-process for 1)."""
    if config.workers == 1:
        runner = make_runner(config)
        try:
            for job in jobs:
                yield runner.run(job)
        finally:
            runner.close()
        return
    ctx = mp.get_context("spawn")  # MuJoCo/EGL contexts do not survive fork
    with ctx.Pool(config.workers, initializer=_init_worker, initargs=(config,)) as pool:
        yield from pool.imap(_run_job, jobs, chunksize=1)


# -- writing -----------------------------------------------------------------------------------------------------
def add_episode(ds, record: EpisodeRecord) -> None:
    """Appends one episode's frames to a LeRobotDataset in write mode and saves it."""
    for t in range(record.num_frames):
        frame = {k: v[t] for k, v in record.frames.items()}
        frame[schema.TASK_KEY] = record.instruction
        ds.add_frame(frame)
    ds.save_episode()


def parts_dir(output: Path) -> Path:
    return output.parent / f"{output.name}.parts"


def chunk_marker(parts: Path, k: int) -> Path:
    return parts / f"chunk_{k:05d}.json"


def check_resumable(config: CollectConfig) -> dict:
    """The settings a collection records; a ``ValueError`` naming the folder to delete when ``config.output`` holds a
    started collection with other settings. Reads only."""
    parts = parts_dir(Path(config.output))
    recorded = {k: v for k, v in asdict(config).items() if k not in ("workers", "overwrite")}
    settings = parts / "settings.json"
    if settings.exists():
        before = json.loads(settings.read_text())
        if before != json.loads(json.dumps(recorded)):
            diff = sorted(k for k in recorded if json.dumps(recorded[k]) != json.dumps(before.get(k)))
            raise ValueError(
                f"{parts} holds a collection started with other settings ({', '.join(diff)}): delete {parts} to "
                "start over with these, or use another --output"
            )
    return recorded


@quiet_writer_logs()
def collect(config: CollectConfig) -> dict:
    """Runs (or resumes) the collection and merges it into ``config.output``. Returns the summary dict."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    output = Path(config.output)
    features = schema.dataset_features(config.num_slots, config.image_size)
    if output.exists():  # checked before any simulation: a wrong schema or a finished dataset stops here
        prepare_output_root(output, features, config.overwrite)
    parts = parts_dir(output)
    parts.mkdir(parents=True, exist_ok=True)
    settings = parts / "settings.json"
    recorded = check_resumable(config)
    if not settings.exists():
        settings.write_text(json.dumps(recorded, indent=1))

    jobs = episode_jobs(config)
    chunks = [jobs[i : i + config.chunk_episodes] for i in range(0, len(jobs), config.chunk_episodes)]
    totals = new_summary()
    done: dict[int, dict] = {}  # chunk -> its summary, in chunk order (the merged datasets' episode order)
    todo = []
    for k in range(len(chunks)):
        marker = chunk_marker(parts, k)
        if marker.exists():
            done[k] = json.loads(marker.read_text())
            if "records" not in done[k]:
                raise ValueError(
                    f"{marker} was written by an older refertrack-collect (2-D catalog); use another --output"
                )
            add_summary(totals, done[k])
        else:
            todo.append(k)

    t0 = time.time()
    new_samples = 0
    bar = tqdm(total=len(jobs), initial=totals["episodes"], desc="collect", unit="ep")
    try:
        for k in todo:
            kinds = ("kept", "failed") if config.keep_failed else ("kept",)
            stage = {kind: staging_path(parts / f"{kind}_{k:05d}") for kind in kinds}
            writers = {}
            for kind, path in stage.items():
                if path.exists():
                    shutil.rmtree(path)
                if (parts / f"{kind}_{k:05d}").exists():  # published by an interrupted run before its marker
                    shutil.rmtree(parts / f"{kind}_{k:05d}")
                writers[kind] = LeRobotDataset.create(config.repo_id, config.fps, features, root=path, use_videos=True)
            summary = new_summary()
            for record in run_jobs(chunks[k], config):
                kind = "kept" if record.success or config.keep == "all" else "failed"
                summary["episodes"] += 1
                summary[kind] += 1
                summary["by_split"][record.job.split][0 if record.success else 1] += 1
                if kind == "kept":
                    summary["samples"] += record.num_frames
                summary["records"].append(episode_outcome(record))
                if kind in writers:
                    add_episode(writers[kind], record)
                new_samples += record.num_frames
                bar.update(1)
                bar.set_postfix(
                    kept=totals["kept"] + summary["kept"],
                    failed=totals["failed"] + summary["failed"],
                    samples_s=f"{new_samples / max(time.time() - t0, 1e-9):.1f}",
                )
            for kind, ds in writers.items():
                ds.finalize()
                n_eps = summary["kept" if kind == "kept" else "failed"]
                if n_eps:
                    publish(stage[kind], parts / f"{kind}_{k:05d}")
                else:
                    shutil.rmtree(stage[kind])
            chunk_marker(parts, k).write_text(json.dumps(summary))
            done[k] = summary
            add_summary(totals, summary)
    finally:
        bar.close()

    elapsed = time.time() - t0
    totals["sim_samples_per_s"] = new_samples / elapsed if new_samples else None
    records = [r for k in sorted(done) for r in done[k]["records"]]
    del totals["records"]
    merge_parts(parts, "kept", output, config, features)
    write_outcomes(output, [r for r in records if r["sr"] or config.keep == "all"])
    if config.keep_failed and totals["failed"]:
        failed = output.parent / f"{output.name}_failed"
        merge_parts(parts, "failed", failed, config, features)
        write_outcomes(failed, [r for r in records if not r["sr"]])
    (output / "meta" / "collect_summary.json").write_text(json.dumps(totals, indent=1))
    return totals


def new_summary() -> dict:
    """Counts of a chunk (or of the whole collection) and the outcome of each episode, in job order."""
    return {"episodes": 0, "kept": 0, "failed": 0, "samples": 0, "by_split": {s: [0, 0] for s in SPLITS}, "records": []}


def add_summary(totals: dict, summary: dict) -> None:
    """Adds a chunk's summary into ``totals``."""
    for key in ("episodes", "kept", "failed", "samples"):
        totals[key] += summary[key]
    for s in SPLITS:
        for j in range(2):
            totals["by_split"][s][j] += summary["by_split"][s][j]
    totals["records"] += summary["records"]


def episode_outcome(record: EpisodeRecord) -> dict:
    """What a user may clean a dataset by: the episode's split, env seed, SR, TR, end reason and length."""
    return {
        "split": record.job.split,
        "env_seed": record.job.env_seed,
        "sr": int(record.success),
        "tr": round(record.tr, 4),
        "end_reason": record.end_reason,
        "length": record.num_frames,
    }


def write_outcomes(root: Path, records: list[dict]) -> None:
    """``meta/collect_episodes.json``: one outcome per episode of the dataset at ``root``, by ``episode_index``.

    LeRobot's own tools (``lerobot-edit-dataset``) do not carry this file to the datasets they write.
    """
    rows = [{"episode_index": i, **r} for i, r in enumerate(records)]
    (Path(root) / OUTCOMES_FILE).write_text(json.dumps(rows, indent=1))


def merge_parts(parts: Path, kind: str, root: Path, config: CollectConfig, features: dict) -> None:
    """Merges the published ``{kind}_XXXXX`` chunk datasets into ``root`` (staged, then renamed)."""
    chunk_roots = sorted(p for p in parts.glob(f"{kind}_[0-9]*") if p.is_dir())
    if not chunk_roots:
        raise RuntimeError(f"no {kind} episodes were collected under {parts}; nothing to merge into {root}")
    repo_id = config.repo_id if kind == "kept" else f"{config.repo_id}_failed"
    merge_lerobot_datasets(chunk_roots, root, repo_id, features)


def parse_args(argv: list[str] | None) -> CollectConfig:
    """The collection config from the command line, validated (and checked against a started collection) before
    anything is written: a bad argument exits 2 with one line."""
    d = CollectConfig()
    p = ArgumentParser(prog="refertrack-collect", description=__doc__.split("\n")[0])
    p.add_argument("--output", default=d.output, help="dataset root to write")
    p.add_argument("--num_episodes", type=int, default=d.num_episodes, help="episodes attempted")
    p.add_argument("--mix", default=":".join(f"{w:g}" for w in d.mix), help="STT:DT:AT weights, e.g. 330:640:330")
    p.add_argument("--image_size", type=int, default=d.image_size)
    p.add_argument("--num_slots", type=int, default=d.num_slots)
    p.add_argument("--workers", type=int, default=d.workers)
    p.add_argument("--chunk_episodes", type=int, default=d.chunk_episodes)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--seed_start", type=int, default=d.seed_start)
    p.add_argument("--max_episode_steps", type=int, default=None)
    p.add_argument("--keep_failed", action="store_true")
    p.add_argument("--repo_id", default=d.repo_id)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--action_noise",
        default="0,0,0",
        help="std of Gaussian noise on the executed vx,vy,wz (m/s, m/s, rad/s); the labels stay the expert's",
    )
    add_variety_args(p)
    a = p.parse_args(argv)
    config = config_from_args(p, a, keep_failed=a.keep_failed)
    checked(p, lambda: check_resumable(config))
    return config


def add_variety_args(p: argparse.ArgumentParser) -> None:
    """The collection-variety flags that ``refertrack-collect`` and ``refertrack-dagger`` share."""
    p.add_argument(
        "--start_yaw_offset_deg",
        default="0,0",
        help="LO,HI: the robot starts turned LO-HI degrees (either side) from facing the target (off-centre starts)",
    )
    p.add_argument(
        "--start_distance_m",
        default=",".join(f"{v:g}" for v in CollectConfig.start_distance_m),
        help="LO,HI: the robot starts LO-HI metres behind the target (the val suites' 1.6-2.6; closer starts show "
        "close-range frames)",
    )
    p.add_argument(
        "--oracle_set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="OracleConfig fields of the labelling expert to change, e.g. safety_s=0.1 predict_s=0.1 end_range=-1 "
        "feedforward=0 (the observable expert: nothing of the target's future route, end point or velocity)",
    )


def parse_numbers(parser: argparse.ArgumentParser, flag: str, text: str, names: str) -> tuple[float, ...]:
    """``"0.1,0,0.2"`` -> one float per comma-separated name of ``names`` (``"vx,vy,wz"``), or the parser's one-line
    error (exit 2) naming ``flag``."""
    count = len(names.split(","))
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count:
        parser.error(f"{flag} must be {count} comma-separated numbers for {names}, got {text!r}")
    return values


def config_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, **fields) -> CollectConfig:
    """The ``CollectConfig`` of the arguments that ``refertrack-collect`` and ``refertrack-dagger`` share, plus
    ``fields``; a bad value is the parser's one-line error (exit 2)."""
    try:
        mix = tuple(float(w) for w in a.mix.split(":"))
    except ValueError:
        p.error(f"--mix must be three numbers STT:DT:AT, got {a.mix!r}")
    noise = parse_numbers(p, "--action_noise", a.action_noise, "vx,vy,wz")
    yaw = parse_numbers(p, "--start_yaw_offset_deg", a.start_yaw_offset_deg, "LO,HI degrees")
    distance = parse_numbers(p, "--start_distance_m", a.start_distance_m, "LO,HI metres")
    oracle = checked(p, lambda: parse_overrides(a.oracle_set))
    shared = dict(
        output=a.output,
        num_episodes=a.num_episodes,
        mix=mix,
        image_size=a.image_size,
        num_slots=a.num_slots,
        workers=a.workers,
        chunk_episodes=a.chunk_episodes,
        seed=a.seed,
        seed_start=a.seed_start,
        max_episode_steps=a.max_episode_steps,
        repo_id=a.repo_id,
        overwrite=a.overwrite,
        action_noise=noise,
        start_yaw_offset_deg=yaw,
        start_distance_m=distance,
        oracle=oracle,
    )
    return checked(p, lambda: CollectConfig(**shared, **fields))


def main(argv: list[str] | None = None) -> None:
    totals = collect(parse_args(argv))
    print(json.dumps(totals, indent=1))


if __name__ == "__main__":
    main()
