"""``refertrack-bench refer``: a checkpoint's refer accuracy on a dataset, by sample kind and catalog case.

The teacher-forced window pass of training (``predict_window``, in eval mode: no wrong-target injection) on seeded
random frames, twice:
- ``history``: the history target boxes (TVBI) from the labels, as in training;
- ``no history``: those boxes zeroed ("not seen"), as on the first steps of an episode, so the slot must come from the
  instruction and the frame alone;
- ``a distractor's track``: on navigation frames whose instruction describes the target, the history boxes of one
  distractor seen in the window (``policy.wrong_track.distractor_track``), as after an identity switch in closed
  loop: the description must overrule the track. Frames without such a distractor are left out of this mode;
- ``the driver's queue``: on a ``refertrack-dagger`` dataset, the boxes the driving checkpoint's TVBI queue held
  (``schema.TVBI_BOX_KEY``: its own referrals, refusals and wrong ones), on the navigation frames where that queue
  differs from the labels' history (the closed-loop histories a deployed policy refers from).
Chance is choosing uniformly among the valid slots and ``<NO_EXIST>``. A model that is right with history and at
chance without it tracks the previous box but does not ground the description; one that is right only when the target
is the most central box has learned where the expert keeps the target, not who it is::

    refertrack-bench refer --policy-path outputs/train/tiny_run1/checkpoints/last/pretrained_model \\
        --dataset-root outputs/data/mix --samples 640
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser, checked


@dataclasses.dataclass
class ReferBenchConfig:
    policy_path: str  # a saved refertrack policy directory (or hub id)
    dataset_root: str  # a LeRobotDataset in the refertrack schema
    samples: int = 640  # frames drawn (without replacement; all of them when the dataset is smaller)
    batch_size: int = 16  # frames per forward pass
    seed: int = 0  # seed of the frame draw and of the distractor-track mode's draw
    video_backend: str = "pyav"  # LeRobot's video decoder
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("samples", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def most_central_slot(boxes: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, K, 4) normalized xyxy, (B, K) 0/1 -> (B,) the valid slot whose centre is nearest the vertical midline."""
    off = ((boxes[..., 0] + boxes[..., 2]) / 2 - 0.5).abs()  # (B, K)
    return off.masked_fill(valid <= 0, float("inf")).argmin(-1)


def _groups(
    is_qa: np.ndarray, n_valid: np.ndarray, absent: np.ndarray, central: np.ndarray, first_seen: np.ndarray
) -> dict[str, np.ndarray]:
    """Named boolean masks over the drawn frames (``central``: the target is the most central valid box;
    ``first_seen``: the instruction names the target only as the first person seen, ``is_first_seen``)."""
    out = {}
    for kind, m in (("nav", ~is_qa), ("qa", is_qa)):
        out[kind] = m
        out[f"{kind}, 1 valid slot, target present"] = m & (n_valid == 1) & ~absent
        out[f"{kind}, >=2 valid slots, target present"] = m & (n_valid >= 2) & ~absent
        out[f"{kind}, >=2 valid, target is the most central"] = m & (n_valid >= 2) & ~absent & central
        off_centre = m & (n_valid >= 2) & ~absent & ~central
        out[f"{kind}, >=2 valid, target is not the most central"] = off_centre
        out[f"{kind}, ... of which the target is described"] = off_centre & ~first_seen
        out[f"{kind}, ... of which the target is the first seen"] = off_centre & first_seen
        out[f"{kind}, >=4 valid slots, target present"] = m & (n_valid >= 4) & ~absent  # crowds
        out[f"{kind}, target absent"] = m & absent
    return out


HISTORY_MODES = ("history", "no history", "a distractor's track", "the driver's queue")


def _with_history(batch: dict, mode: str, first_seen: list[bool]) -> tuple[dict, torch.Tensor]:
    """The batch with the TVBI history of ``mode`` (``HISTORY_MODES``), and (B,) bool: the frames that mode measures."""
    from lerobot_refertrack.policy.wrong_track import distractor_track

    b = batch[schema.CATALOG_VALID_KEY].shape[0]
    if mode == "history":
        return batch, torch.ones(b, dtype=torch.bool)
    if mode == "no history":
        return {key: v for key, v in batch.items() if key != schema.TARGET_BOX_KEY}, torch.ones(b, dtype=torch.bool)
    is_qa = batch[schema.SAMPLE_IS_QA_KEY].reshape(b, -1)[:, -1] > 0.5  # (B,)
    window = batch[schema.TARGET_BOX_KEY].float()  # (B, T, 4)
    if mode == "the driver's queue":
        if schema.TVBI_BOX_KEY not in batch:  # a dataset from before the column: nothing to measure
            return batch, torch.zeros(b, dtype=torch.bool)
        queued = batch[schema.TVBI_BOX_KEY].float()[:, :-1]  # (B, T-1, 4)
        differs = (queued - window[:, :-1]).abs().amax((1, 2)) > 1e-6  # (B,)
        return {**batch, schema.TARGET_BOX_KEY: torch.cat([queued, window[:, -1:]], 1)}, (differs & ~is_qa).cpu()
    rows = ~is_qa & ~torch.tensor(first_seen, device=is_qa.device)
    slot = batch[schema.TARGET_SLOT_KEY].reshape(b, -1)[:, -1].long()  # (B,)
    cat, valid = batch[schema.CATALOG_BOXES_KEY].float(), batch[schema.CATALOG_VALID_KEY].float()  # (B, T, K, 4)
    boxes, swapped = distractor_track(cat, valid, batch[schema.CATALOG_TRACK_ID_KEY], slot, rows, 1.0)
    return {**batch, schema.TARGET_BOX_KEY: torch.cat([boxes, window[:, -1:]], 1)}, swapped.cpu()


def refer_table(cfg: ReferBenchConfig) -> list[dict]:
    """Rows ``{group, history, n, acc, chance, pred_no_exist, pred_central}``; groups with no frame are left out.
    ``pred_central``: the share of frames where the model chose the most central valid box (position, not identity,
    where the target is not that box)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy
    from lerobot_refertrack.sim.instructions import is_first_seen

    policy = RefertrackPolicy.from_pretrained(cfg.policy_path)
    if not policy.config.use_refer_cot:
        raise ValueError(f"{cfg.policy_path} was trained with use_refer_cot=False: it makes no refer decision")
    policy.to(cfg.device).eval()
    pre, _ = make_pre_post_processors(
        policy.config,
        pretrained_path=cfg.policy_path,
        preprocessor_overrides={"device_processor": {"device": cfg.device}},
    )
    meta = LeRobotDatasetMetadata("local/refer_bench", root=cfg.dataset_root)
    ds = LeRobotDataset(
        "local/refer_bench",
        root=cfg.dataset_root,
        delta_timestamps=resolve_delta_timestamps(policy.config, meta),
        video_backend=cfg.video_backend,
    )
    rng = np.random.default_rng(cfg.seed)
    idx = rng.choice(len(ds), size=min(cfg.samples, len(ds)), replace=False)
    torch.manual_seed(cfg.seed)  # the distractor drawn per frame in the "a distractor's track" mode
    k = policy.config.num_slots
    records: dict[str, list] = {mode: [] for mode in HISTORY_MODES}  # per frame (correct, n_valid, absent, is_qa,
    # pred_absent, target_is_central, pred_is_central, first_seen)
    with torch.no_grad():
        for start in tqdm(range(0, len(idx), cfg.batch_size), desc="refer", unit="batch"):
            frames = [ds[int(j)] for j in idx[start : start + cfg.batch_size]]
            first_seen = [is_first_seen(f[schema.TASK_KEY]) for f in frames]
            batch = pre(torch.utils.data.default_collate(frames))
            valid = batch[schema.CATALOG_VALID_KEY][:, -1]  # (B, K)
            n_valid = valid.sum(-1).cpu()  # (B,)
            central = most_central_slot(batch[schema.CATALOG_BOXES_KEY][:, -1], valid).cpu()  # (B,)
            for mode in HISTORY_MODES:
                b, keep = _with_history(batch, mode, first_seen)
                out = policy.predict_window(b, teacher_slot=True)
                pred, label = out["refer_logits"].argmax(-1).cpu(), out["slot_label"].cpu()  # (B,), (B,)
                per_frame = zip(
                    (pred == label).tolist(),
                    n_valid.tolist(),
                    (label == k).tolist(),
                    out["is_qa"].tolist(),
                    (pred == k).tolist(),
                    (label == central).tolist(),
                    (pred == central).tolist(),
                    first_seen,
                )
                records[mode] += [r for r, kept in zip(per_frame, keep.tolist()) if kept]
    rows = []
    for history, recs in records.items():
        if not recs:
            continue
        correct, n_valid, absent, is_qa, pred_absent, central, pred_central, first = (np.asarray(c) for c in zip(*recs))
        masks = _groups(is_qa.astype(bool), n_valid, absent.astype(bool), central.astype(bool), first.astype(bool))
        for group, m in masks.items():
            if m.any():
                rows.append(
                    {
                        "group": group,
                        "history": history,
                        "n": int(m.sum()),
                        "acc": float(correct[m].mean()),
                        "chance": float((1.0 / (n_valid[m] + 1)).mean()),
                        "pred_no_exist": float(pred_absent[m].mean()),
                        "pred_central": float(pred_central[m].mean()),
                    }
                )
    return rows


def format_rows(rows: list[dict]) -> str:
    """A Markdown table of ``refer_table``'s rows."""
    head = "| frames | TVBI history | n | refer acc | chance | predicted <NO_EXIST> | predicted the most central box |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        stats = " | ".join(f"{r[c]:.3f}" for c in ("acc", "chance", "pred_no_exist", "pred_central"))
        lines.append(f"| {r['group']} | {r['history']} | {r['n']} | {stats} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    d = {f.name: f.default for f in dataclasses.fields(ReferBenchConfig)}
    p = ArgumentParser(prog="refertrack-bench refer", description=__doc__.split("\n")[0])
    p.add_argument("--policy-path", required=True)
    p.add_argument("--dataset-root", required=True)
    p.add_argument("--samples", type=int, default=d["samples"])
    p.add_argument("--batch-size", type=int, default=d["batch_size"])
    p.add_argument("--seed", type=int, default=d["seed"])
    p.add_argument("--video-backend", default=d["video_backend"])
    p.add_argument("--device", default=d["device"])
    a = p.parse_args(argv)
    cfg = checked(
        p,
        lambda: ReferBenchConfig(
            a.policy_path, a.dataset_root, a.samples, a.batch_size, a.seed, a.video_backend, a.device
        ),
    )
    print(format_rows(refer_table(cfg)))


if __name__ == "__main__":
    main()
