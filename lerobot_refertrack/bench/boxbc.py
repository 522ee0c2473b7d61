"""``refertrack-bench boxbc``: how far a dataset's labels take a controller that refers perfectly and sees only boxes.

It fits an MLP from what the policy reads about its target, the target's catalog box over the last ``history``
frames (newest first, with a presence flag; from the dataset's target slot) and the measured velocity, to the label
command, on every nav row of a dataset in our schema. Then it drives that MLP on the val suites through
``refertrack-bench eval``'s loop, handed the ground-truth target row every step (a perfect referral; K when the target
is not in the catalog, which it sees as an absent box)::

    refertrack-bench boxbc --dataset outputs/retrain6/dagger2_agg --splits STT,DT --n-episodes 30

With ``--dagger-rounds N`` it first runs DAgger on the controller itself: each round, the fitted MLP drives
``--dagger-episodes`` training episodes (the expert's command executed with probability beta), the oracle (with
``--oracle-set``'s changes, as the dataset's collection) labels every state, the rows join the dataset's and the MLP is
fitted again. That is the ceiling of a box controller once DAgger has shown it its own mistakes.

The rows are a ceiling for the waypoint head of a checkpoint trained on those labels, as far as boxes and speed can
tell: what is left between them and the oracle needs the frames (walls, doors) or more memory. Minutes on a CPU,
against an hour and a half for a retrain. The output folder is ``refertrack-bench eval``'s, plus ``fit.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.baselines import catalog_of, gt_target_slot
from lerobot_refertrack.bench.labels import MLP, box_history
from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.data.dagger import BETA_STREAM
from lerobot_refertrack.data.episode import EpisodeJob, EpisodeRecord, EpisodeRunner
from lerobot_refertrack.expert.oracle import OracleConfig, parse_overrides

COLUMNS = (  # read from the dataset, each (N, D)
    schema.STATE_KEY,
    schema.CATALOG_BOXES_KEY,
    schema.TARGET_SLOT_KEY,
    schema.ACTION_KEY,
    schema.SAMPLE_IS_QA_KEY,
)


@dataclass
class BoxBCConfig:
    dataset: str  # root of a LeRobotDataset in our schema (nav rows are used, Refer-QA rows skipped)
    history: int = 8  # frames of the target's box (the tiny preset's history_len)
    state: bool = True  # also read the measured velocity, as the policy does (state_input)
    hidden: int = 256  # MLP width
    fit_steps: int = 6000  # Adam steps of the fit, batches of 256
    seed: int = 0
    dagger_rounds: int = 0  # rounds of DAgger on the controller before the evaluation
    dagger_episodes: int = 50  # training episodes rolled out per round
    dagger_betas: tuple[float, ...] = (0.5, 0.25)  # per round (the last repeats): P(a step executes the expert)
    dagger_seed_start: int = 500_000  # first training seed of round 1 (round r: + (r - 1) * dagger_episodes)
    start_yaw_offset_deg: tuple[float, float] = (0.0, 25.0)  # rollout starts turned this far, as make retrain's

    def __post_init__(self) -> None:
        if self.history < 1 or self.hidden < 1 or self.fit_steps < 1:
            raise ValueError(
                f"history, hidden and fit_steps must be >= 1, got {self.history}, {self.hidden}, {self.fit_steps}"
            )
        if self.dagger_rounds < 0 or self.dagger_episodes < 1:
            raise ValueError(
                f"dagger_rounds must be >= 0 and dagger_episodes >= 1, got {self.dagger_rounds}, {self.dagger_episodes}"
            )
        if not self.dagger_betas or any(not 0.0 <= b <= 1.0 for b in self.dagger_betas):
            raise ValueError(f"dagger_betas must be probabilities in [0, 1], got {self.dagger_betas}")

    def beta(self, round_index: int) -> float:
        """DAgger's beta of round ``round_index`` (1-based): its entry of ``dagger_betas``, the last beyond them."""
        return self.dagger_betas[min(round_index, len(self.dagger_betas)) - 1]


def features(boxes: list[np.ndarray], state: np.ndarray, config: BoxBCConfig) -> np.ndarray:
    """(history * 5 + 3,) one row of inputs: ``box_history`` of the episode's target boxes so far ((4,) normalized
    xyxy, zeros when absent), then the measured velocity (3,) (zeros with ``state`` off)."""
    v = np.asarray(state, dtype=np.float64) if config.state else np.zeros(3)
    return np.concatenate([box_history(boxes, config.history), v])


def target_row(boxes: np.ndarray, slot: int) -> np.ndarray:
    """(4,) the catalog row ``slot`` of (K, 4) ``boxes``, zeros for K (<NO_EXIST>: no target in the catalog)."""
    return boxes[slot] if 0 <= slot < len(boxes) else np.zeros(4)


def training_rows(columns: dict[str, np.ndarray], config: BoxBCConfig) -> tuple[np.ndarray, np.ndarray]:
    """(x (N, F), y (N, 3)) from a dataset's columns in frame order: every nav frame's features and its label
    command. columns: ``COLUMNS`` as (N, D) arrays plus ``episode_index`` and ``frame_index`` (N,)."""
    boxes_all = columns[schema.CATALOG_BOXES_KEY]
    k = boxes_all.shape[1] // 4
    order = np.lexsort((columns["frame_index"], columns["episode_index"]))  # episode, then frame
    x, y, last_ep, boxes = [], [], None, []
    for i in order:
        if columns[schema.SAMPLE_IS_QA_KEY][i, 0] > 0:
            continue
        if columns["episode_index"][i] != last_ep:
            last_ep, boxes = columns["episode_index"][i], []
        slot = int(columns[schema.TARGET_SLOT_KEY][i, 0])
        boxes.append(target_row(boxes_all[i].reshape(k, 4), slot))
        x.append(features(boxes, columns[schema.STATE_KEY][i], config))
        y.append(columns[schema.ACTION_KEY][i, :3])
    if not x:
        raise ValueError("the dataset has no nav rows (every row is a Refer-QA sample)")
    x_arr, y_arr = np.asarray(x), np.asarray(y, dtype=np.float64)
    bad = np.flatnonzero(~(np.isfinite(x_arr).all(1) & np.isfinite(y_arr).all(1)))
    if bad.size:
        raise ValueError(f"{bad.size} nav rows hold a non-finite box, velocity or label (the first: nav row {bad[0]})")
    return x_arr, y_arr


def read_columns(root: str) -> dict[str, np.ndarray]:
    """The numeric columns ``training_rows`` needs, read from the dataset's parquet files (no video decoded)."""
    from lerobot.datasets import LeRobotDataset

    if not (Path(root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"--dataset {root!r} is not a LeRobotDataset root (no meta/info.json)")
    ds = LeRobotDataset("local/boxbc", root=root)
    cols = ds.hf_dataset.with_format("numpy")
    missing = [c for c in COLUMNS if c not in ds.meta.features]
    if missing:
        raise ValueError(f"--dataset {root!r} lacks the columns {missing} of our schema")
    out = {c: np.asarray(cols[c], dtype=np.float64).reshape(len(ds), -1) for c in COLUMNS}
    for c in ("episode_index", "frame_index"):
        out[c] = np.asarray(cols[c]).reshape(-1)
    return out


class BoxBCController:
    """The fitted MLP as a baseline controller (``baselines``' interface), on the ground-truth target row."""

    def __init__(self, model: MLP, config: BoxBCConfig) -> None:
        self.model, self.config = model, config
        self.boxes: list[np.ndarray] = []

    def reset(self, obs: dict, env) -> None:
        self.boxes = []

    def act(self, obs: dict, env) -> tuple[np.ndarray, int | None]:
        slot = gt_target_slot(obs, env.unwrapped.sim_state())
        self.boxes.append(target_row(catalog_of(obs)[0], slot))
        x = features(self.boxes, np.asarray(obs["agent_pos"]), self.config)  # (F,)
        return self.model.predict(x[None])[0].astype(np.float32), slot


class BoxBCDriver:
    """DAgger's driver (``episode.Driver``): executes the controller's command on the ground-truth target row, or
    the expert's with probability ``beta`` (seeded per episode and step as ``refertrack-dagger``'s)."""

    def __init__(self, controller: BoxBCController, runner: EpisodeRunner, beta: float) -> None:
        self.controller, self.runner, self.beta = controller, runner, beta

    def reset(self, job: EpisodeJob) -> None:
        self.controller.boxes = []

    def act(self, obs: dict, instruction: str, expert_action: np.ndarray, job: EpisodeJob, step: int) -> np.ndarray:
        command, _ = self.controller.act(obs, self.runner.env(job.split))  # every step: its box history
        draw = np.random.default_rng([job.seed, job.index, step, BETA_STREAM]).uniform()
        return np.asarray(expert_action if draw < self.beta else command, dtype=np.float32)


def record_columns(records: list[EpisodeRecord]) -> dict[str, np.ndarray]:
    """Episode records as ``training_rows``' columns ((N, D) float64 per key of ``COLUMNS``, episode and frame)."""
    out = {
        c: np.concatenate([r.frames[c].reshape(r.num_frames, -1) for r in records]).astype(np.float64) for c in COLUMNS
    }
    out["episode_index"] = np.concatenate([np.full(r.num_frames, i) for i, r in enumerate(records)])
    out["frame_index"] = np.concatenate([np.arange(r.num_frames) for r in records])
    return out


def dagger(
    model: MLP,
    x: np.ndarray,
    y: np.ndarray,
    config: BoxBCConfig,
    oracle: OracleConfig,
    image_size: int,
    num_slots: int,
    max_steps: int,
) -> tuple[MLP, np.ndarray, np.ndarray, list[dict]]:
    """``config.dagger_rounds`` rounds of DAgger from ``model`` fitted on rows (x (N, F), y (N, 3)), with episodes of
    at most ``max_steps``: returns the last model, the aggregated rows and each round's rollout summary."""
    from tqdm import tqdm

    from lerobot_refertrack.data.collect import CollectConfig, episode_jobs

    controller = BoxBCController(model, config)
    runner = EpisodeRunner(
        image_size,
        num_slots,
        oracle=oracle,
        max_episode_steps=max_steps,
        start_yaw_offset_deg=config.start_yaw_offset_deg,
    )
    summaries = []
    try:
        for r in range(1, config.dagger_rounds + 1):
            runner.driver = BoxBCDriver(controller, runner, config.beta(r))
            jobs = episode_jobs(
                CollectConfig(
                    num_episodes=config.dagger_episodes,
                    seed=config.seed + r,
                    seed_start=config.dagger_seed_start + (r - 1) * config.dagger_episodes,
                    image_size=image_size,
                    num_slots=num_slots,
                )
            )
            records = []
            with tqdm(jobs, desc=f"boxbc dagger {r}", unit="ep") as bar:
                for job in bar:
                    records.append(runner.run(job))
                    bar.set_postfix(sr=f"{100 * np.mean([rec.success for rec in records]):.1f}")
            rx, ry = training_rows(record_columns(records), config)
            x, y = np.concatenate([x, rx]), np.concatenate([y, ry])
            controller.model = MLP(x, y, config.fit_steps, config.seed + r, config.hidden)
            summaries.append(
                {
                    "round": r,
                    "beta": config.beta(r),
                    "rollout_sr": round(100 * float(np.mean([rec.success for rec in records])), 1),
                    "rows_added": len(rx),
                }
            )
    finally:
        runner.close()
    return controller.model, x, y, summaries


def main(argv: list[str] | None = None) -> None:
    from lerobot_refertrack.bench import eval as bench_eval

    p = ArgumentParser(prog="refertrack-bench boxbc", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", required=True, help="LeRobotDataset root in our schema (refertrack-collect, -dagger)")
    p.add_argument("--splits", default="STT,DT", help="comma-separated, of STT, DT, AT")
    p.add_argument("--n-episodes", type=int, default=30, help="per split, the first of the val suite")
    p.add_argument("--history", type=int, default=8, help="frames of the target's box")
    p.add_argument("--no-state", action="store_true", help="do not read the measured velocity")
    p.add_argument("--fit-steps", type=int, default=6000)
    p.add_argument("--episode-length", type=int, default=300)
    p.add_argument("--dagger-rounds", type=int, default=0, help="rounds of DAgger on the controller first")
    p.add_argument("--dagger-episodes", type=int, default=50, help="training episodes per DAgger round")
    p.add_argument("--dagger-betas", default="0.5,0.25", help="per round, P(a step executes the expert)")
    p.add_argument(
        "--oracle-set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="OracleConfig changes of DAgger's labelling expert (those the dataset was collected with)",
    )
    p.add_argument("--out", default="outputs/bench_boxbc")
    a = p.parse_args(argv)
    try:
        betas = tuple(float(b) for b in a.dagger_betas.split(","))
    except ValueError:
        p.error(f"--dagger-betas must be comma-separated probabilities, got {a.dagger_betas!r}")
    config = checked(
        p,
        lambda: BoxBCConfig(
            dataset=a.dataset,
            history=a.history,
            state=not a.no_state,
            fit_steps=a.fit_steps,
            dagger_rounds=a.dagger_rounds,
            dagger_episodes=a.dagger_episodes,
            dagger_betas=betas,
        ),
    )
    oracle = checked(p, lambda: parse_overrides(a.oracle_set))
    eval_config = checked(
        p,
        lambda: bench_eval.EvalConfig(
            methods=["boxbc"],
            splits=[s.strip() for s in a.splits.split(",")],
            n_episodes=a.n_episodes,
            episode_length=a.episode_length,
            videos=0,
            out=a.out,
        ),
    )
    t0 = time.time()
    columns = checked(p, lambda: read_columns(a.dataset))
    x, y = training_rows(columns, config)
    model = MLP(x, y, config.fit_steps, config.seed, config.hidden)
    fit = {**asdict(config), "oracle_set": a.oracle_set, "dataset_rows": len(x)}
    if config.dagger_rounds:
        num_slots = columns[schema.CATALOG_BOXES_KEY].shape[1] // 4
        model, x, y, fit["dagger"] = dagger(
            model, x, y, config, oracle, eval_config.image_size, num_slots, eval_config.episode_length
        )
    mse = ((model.predict(x) - y) ** 2).mean(0)  # (3,) training error per axis
    fit.update(rows=len(x), train_mse=dict(zip(schema.STATE_NAMES, np.round(mse, 4).tolist())))
    fit["fit_s"] = round(time.time() - t0, 1)
    print(json.dumps(fit))
    method = bench_eval.BaselineMethod("boxbc", lambda: BoxBCController(model, config))
    bench_eval.run(eval_config, methods=[method])
    (Path(a.out) / "fit.json").write_text(json.dumps(fit, indent=1))


if __name__ == "__main__":
    main()
