"""A checkpoint in ``lerobot-rollout``'s own control loop, on the simulated robot, from pixels only.

The robot sends its ``front`` camera and ``.vel`` state; the checkpoint's preprocessor detects people (its detector
step, ``--policy.detector`` at training time), builds the catalog, and the policy drives. The robot writes the
episode's SR / TR / CR (or, if LeRobot's ``--duration`` ends first, the TR so far) to ``--metrics``.

    python examples/rollout_sim.py --policy-path outputs/train/.../pretrained_model --split DT --seed 0 --steps 100
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from lerobot_refertrack.robot import episode_instruction


def rollout_command(policy_path: str, split: str, seed: int, steps: int, image_size: int, duration_s: float, metrics):
    return [
        str(Path(sys.executable).parent / "lerobot-rollout"),
        "--robot.type=evt_track_robot",
        f"--robot.split={split}",
        f"--robot.seed={seed}",
        f"--robot.max_episode_steps={steps}",
        f"--robot.image_size={image_size}",
        f"--robot.metrics_path={metrics}",
        f"--policy.path={policy_path}",
        f"--task={episode_instruction(split, seed)}",
        f"--duration={duration_s}",
        "--fps=10",
        "--device=cpu",
        "--play_sounds=false",
    ]


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", required=True)
    ap.add_argument("--split", default="DT", choices=("STT", "DT", "AT"))
    ap.add_argument("--seed", type=int, default=0, help="val-suite episode")
    ap.add_argument("--steps", type=int, default=100, help="the episode's step cap")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--duration", type=float, default=0.0, help="LeRobot's wall-clock limit (0: steps / 10 Hz + 20 s)")
    ap.add_argument("--metrics", type=Path, default=Path("outputs/rollout_sim/episodes.jsonl"))
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    a.metrics.unlink(missing_ok=True)
    duration = a.duration or a.steps / 10 + 20
    subprocess.run(
        rollout_command(a.policy_path, a.split, a.seed, a.steps, a.image_size, duration, a.metrics), check=True
    )
    lines = [json.loads(x) for x in a.metrics.read_text().splitlines()]
    for ln in lines:
        print(ln)
    return lines


if __name__ == "__main__":
    main()
