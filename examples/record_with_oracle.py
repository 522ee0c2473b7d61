"""Oracle demonstrations through ``lerobot-record``: the simulated robot, the oracle teleoperator, LeRobot's loop.

``lerobot-record`` stores one task string per run, while every simulator episode has its own instruction, so this
script runs it once per episode seed, with that episode's instruction as ``--dataset.single_task`` and
``--dataset.episode_time_s`` = steps / fps (LeRobot's episode is then the simulator's), and merges the one-episode
datasets with LeRobot's ``aggregate_datasets``. (``lerobot-record --resume`` would append instead, but it needs the
``deepdiff`` extra.)

    python examples/record_with_oracle.py --root outputs/oracle_demo --split DT --seeds 0 1 --steps 50
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from lerobot_refertrack.robot import episode_instruction

FPS = 10  # the simulator's control rate


def record_command(root: Path, repo_id: str, split: str, seed: int, steps: int, image_size: int, metrics: Path) -> list:
    return [
        str(Path(sys.executable).parent / "lerobot-record"),
        "--robot.type=evt_track_robot",
        f"--robot.split={split}",
        f"--robot.seed={seed}",
        "--robot.suite=null",  # training episodes (seed-sampled), never the val suites
        f"--robot.max_episode_steps={steps}",
        f"--robot.image_size={image_size}",
        f"--robot.metrics_path={metrics}",
        "--teleop.type=evt_track_oracle",
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        f"--dataset.single_task={episode_instruction(split, seed, suite=None)}",
        f"--dataset.fps={FPS}",
        f"--dataset.episode_time_s={steps / FPS}",
        "--dataset.reset_time_s=0",
        "--dataset.num_episodes=1",
        "--dataset.push_to_hub=false",
        "--play_sounds=false",
    ]


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=Path("outputs/oracle_demo"))
    ap.add_argument("--repo-id", default="local/evt_track_oracle_demo")
    ap.add_argument("--split", default="DT", choices=("STT", "DT", "AT"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--steps", type=int, default=50, help="simulator steps per episode")
    ap.add_argument("--image-size", type=int, default=128)
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    from lerobot.datasets import aggregate_datasets

    parts = a.root.parent / (a.root.name + "_parts")
    for d in (a.root, parts):
        if d.exists():
            shutil.rmtree(d)
    metrics = a.root.parent / (a.root.name + "_episodes.jsonl")
    metrics.unlink(missing_ok=True)
    ids, roots = [], []
    for seed in a.seeds:
        ids.append(f"{a.repo_id}_seed{seed}")
        roots.append(parts / f"seed{seed}")
        subprocess.run(record_command(roots[-1], ids[-1], a.split, seed, a.steps, a.image_size, metrics), check=True)
    aggregate_datasets(repo_ids=ids, aggr_repo_id=a.repo_id, roots=roots, aggr_root=a.root)
    shutil.rmtree(parts)
    print(f"recorded {len(a.seeds)} oracle episodes into {a.root}; SR / TR / CR per episode in {metrics}")
    return a.root


if __name__ == "__main__":
    main()
