"""``refertrack-dagger``: DAgger with the oracle. A checkpoint drives, the oracle labels every state it visits.

Each episode runs on a training seed (``--seed_start`` sets them; use seeds the expert collection did not): the
checkpoint's command is executed (the expert's with probability ``--expert_mix``, DAgger's beta), and every frame is
written with the oracle's command as its action and the ground-truth target slot, box and attributes as its labels,
and the box the checkpoint's TVBI queue received as ``schema.TVBI_BOX_KEY`` (its closed-loop history), in the same
LeRobotDataset schema as ``refertrack-collect`` (it *is* ``refertrack-collect``'s machinery: chunked, staged and
resumable; every episode is kept, failed ones included, since the states a failing policy visits are the ones to
learn). ``--aggregate`` then merges this round with earlier datasets into ``<output>_agg``, the next round's
training navigation data::

    refertrack-dagger --policy_path outputs/train/r0/checkpoints/last/pretrained_model --output outputs/data/dagger1 \\
        --num_episodes 100 --seed_start 100000 --image_size 128 --num_slots 8 --aggregate outputs/data/nav
    refertrack-mix --nav outputs/data/dagger1_agg --qa outputs/data/qa --output outputs/data/mix1

LeRobot's own ``--strategy.type=dagger`` rollout is a human-in-the-loop tool that records only robot features, so it
cannot label the catalog or the target slot; this one labels from the simulator state.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.data.collect import CollectConfig, add_variety_args, collect, config_from_args
from lerobot_refertrack.data.dataset_io import merge_lerobot_datasets, num_slots_of, read_features
from lerobot_refertrack.data.episode import NOISE_STREAM, EpisodeJob

BETA_STREAM = 37  # rng stream id of the expert-or-policy draw: rng(seed, episode, step, BETA_STREAM)


class PolicyDriver:
    """Executes a checkpoint's command (``rollout.PolicyRunner``, one sub-env), or the expert's with probability
    ``expert_mix``, plus optional Gaussian noise of ``noise_std``. ``policy_path`` may carry evaluation switches as
    ``refertrack-bench eval`` writes them (``path@fallback_stop=false@steer_free_space=floor``), so the states
    visited are those of the policy as it is deployed."""

    def __init__(
        self,
        policy_path: str,
        expert_mix: float = 0.0,
        noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0),
        device: str = "cpu",
    ) -> None:
        from lerobot_refertrack.rollout import PolicyRunner

        if not 0.0 <= expert_mix <= 1.0:
            raise ValueError(f"expert_mix must be in [0, 1], got {expert_mix}")
        path, switches = driver_switches(policy_path)
        self.runner = PolicyRunner(path, device, switches=switches)
        self.expert_mix, self.noise_std = float(expert_mix), np.asarray(noise_std, dtype=np.float64)
        self.policy_steps = 0  # steps whose executed command was the policy's (for the summary)
        self.steps = 0
        self.tvbi_box: np.ndarray | None = None  # (4,) the box the policy's TVBI queue got last step (Driver)

    def reset(self, job: EpisodeJob) -> None:
        self.runner.reset()

    def act(self, obs: dict, instruction: str, expert_action: np.ndarray, job: EpisodeJob, step: int) -> np.ndarray:
        from lerobot_refertrack.rollout import batched

        actions, _ = self.runner.act(batched(obs), [instruction])  # the policy steps every frame (its memory)
        self.tvbi_box = self.runner.policy.last_output["tvbi_box"][0].cpu().numpy().astype(np.float32)
        use_expert = (
            self.expert_mix > 0
            and np.random.default_rng([job.seed, job.index, step, BETA_STREAM]).uniform() < self.expert_mix
        )
        cmd = np.asarray(expert_action if use_expert else actions[0], dtype=np.float64)
        if (self.noise_std > 0).any():
            cmd = (
                cmd + np.random.default_rng([job.seed, job.index, step, NOISE_STREAM]).normal(0, 1, 3) * self.noise_std
            )
        self.steps += 1
        self.policy_steps += int(not use_expert)
        return cmd.astype(np.float32)


def driver_switches(spec: str) -> tuple[str, dict]:
    """``"ckpt@fallback_stop=false"`` -> (``"ckpt"``, {fallback_stop: False}), by ``bench.eval.split_switches``.
    Switches that read the env's ground-truth target box (``@gtbox``, ``refer_from=ground_truth``) are refused: the
    driver must act on what a deployed policy sees."""
    from lerobot_refertrack.bench.eval import split_switches

    path, switches = split_switches(spec)
    if "@" in path or switches.get("refer_from", "model") == "ground_truth":
        raise ValueError(f"--policy_path {spec!r}: ground-truth switches (@gtbox, refer_from=ground_truth) can't drive")
    return path, switches


def aggregate_rounds(sources: list[Path], output: Path) -> Path:
    """Merges ``sources`` (same schema) into ``output`` with LeRobot's ``aggregate_datasets``; returns ``output``."""
    missing = [str(s) for s in sources if not (Path(s) / "meta" / "info.json").is_file()]
    if missing:
        raise FileNotFoundError(f"--aggregate: not LeRobotDataset roots: {missing}")
    features = read_features(sources[0])
    k = num_slots_of(features, sources[0])
    size = int(features[schema.IMAGE_KEY]["shape"][0])
    merge_lerobot_datasets(list(sources), output, "local/refertrack_dagger_agg", schema.dataset_features(k, size))
    return output


def parse_args(argv: list[str] | None) -> tuple[CollectConfig, list[Path]]:
    d = CollectConfig()
    p = argparse.ArgumentParser(prog="refertrack-dagger", description=__doc__.split("\n")[0])
    p.add_argument(
        "--policy_path",
        required=True,
        help="the checkpoint that drives (a saved policy directory), optionally with refertrack-bench eval's "
        "@name=value switches",
    )
    p.add_argument("--output", required=True, help="dataset root of this round")
    p.add_argument("--num_episodes", type=int, default=d.num_episodes)
    p.add_argument("--mix", default=":".join(f"{w:g}" for w in d.mix), help="STT:DT:AT weights")
    p.add_argument("--image_size", type=int, default=d.image_size)
    p.add_argument("--num_slots", type=int, default=d.num_slots)
    p.add_argument("--workers", type=int, default=1, help="simulating processes (each loads the checkpoint)")
    p.add_argument("--chunk_episodes", type=int, default=d.chunk_episodes)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--seed_start", type=int, default=100_000, help="first training seed (away from the expert's)")
    p.add_argument("--max_episode_steps", type=int, default=None)
    p.add_argument("--expert_mix", type=float, default=0.0, help="DAgger's beta: P(a step executes the expert)")
    p.add_argument("--action_noise", default="0,0,0", help="std of noise on the executed vx,vy,wz")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repo_id", default="local/refertrack_dagger")
    p.add_argument("--overwrite", action="store_true")
    add_variety_args(p)
    p.add_argument("--aggregate", default="", help="comma-separated earlier dataset roots to merge with this round")
    a = p.parse_args(argv)
    try:
        path, _ = driver_switches(a.policy_path)
    except ValueError as err:
        p.error(str(err))
    if not (Path(path) / "config.json").is_file():
        p.error(f"--policy_path {a.policy_path!r}: {path!r} is not a saved policy directory (no config.json)")
    config = config_from_args(
        p, a, keep="all", policy_path=a.policy_path, expert_mix=a.expert_mix, policy_device=a.device
    )
    return config, [Path(s.strip()) for s in a.aggregate.split(",") if s.strip()]


def main(argv: list[str] | None = None) -> None:
    config, earlier = parse_args(argv)
    totals = collect(config)
    if earlier:
        out = Path(config.output)
        totals["aggregate"] = str(aggregate_rounds([*earlier, out], out.parent / f"{out.name}_agg"))
    print(json.dumps(totals, indent=1))


if __name__ == "__main__":
    main()
