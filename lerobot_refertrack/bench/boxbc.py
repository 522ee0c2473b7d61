"""``refertrack-bench boxbc``: how far a dataset's labels take a controller that refers perfectly and sees only boxes.

It fits an MLP from what the policy reads about its target, the target's catalog box over the last ``history``
frames (newest first, with a presence flag; from the dataset's target slot) and the measured velocity, to the label
command, on every nav row of a dataset in our schema. Then it drives that MLP on the val suites through
``refertrack-bench eval``'s loop, handed the ground-truth target row every step (a perfect referral; K when the target
is not in the catalog, which it sees as an absent box)::

    refertrack-bench boxbc --dataset outputs/retrain6/dagger2_agg --splits STT,DT --n-episodes 30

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

    def __post_init__(self) -> None:
        if self.history < 1 or self.hidden < 1 or self.fit_steps < 1:
            raise ValueError(
                f"history, hidden and fit_steps must be >= 1, got {self.history}, {self.hidden}, {self.fit_steps}"
            )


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
    p.add_argument("--out", default="outputs/bench_boxbc")
    a = p.parse_args(argv)
    config = checked(
        p, lambda: BoxBCConfig(dataset=a.dataset, history=a.history, state=not a.no_state, fit_steps=a.fit_steps)
    )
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
    x, y = training_rows(checked(p, lambda: read_columns(a.dataset)), config)
    model = MLP(x, y, config.fit_steps, config.seed, config.hidden)
    mse = ((model.predict(x) - y) ** 2).mean(0)  # (3,) training error per axis
    fit = {**asdict(config), "rows": len(x), "train_mse": dict(zip(schema.STATE_NAMES, np.round(mse, 4).tolist()))}
    fit["fit_s"] = round(time.time() - t0, 1)
    print(json.dumps(fit))
    method = bench_eval.BaselineMethod("boxbc", lambda: BoxBCController(model, config))
    bench_eval.run(eval_config, methods=[method])
    (Path(a.out) / "fit.json").write_text(json.dumps(fit, indent=1))


if __name__ == "__main__":
    main()
