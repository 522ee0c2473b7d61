"""``scripts/retrain.sh``'s command sequence, run with stand-in console scripts that record their arguments.

The real commands are tested where they live (collect, dagger, mix, ``lerobot-train``); here only the order and the
paths that one command hands to the next: from nothing, and going on with a stopped run (``FIRST_ROUND``).
"""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "retrain.sh"
TOOLS = (
    "refertrack-collect",
    "refertrack-referqa",
    "refertrack-mix",
    "lerobot-train",
    "lerobot-edit-dataset",
    "python",
)
# A stand-in that logs its name and arguments; lerobot-train also leaves the checkpoint the next round reads.
STAND_IN = """#!/usr/bin/env bash
echo "$(basename "$0") $*" >> "$LOG"
if [ "$(basename "$0")" = lerobot-train ]; then
  for a in "$@"; do case "$a" in --output_dir=*) out="${a#--output_dir=}";; esac; done
  mkdir -p "$out/checkpoints/last/pretrained_model" && touch "$out/checkpoints/last/pretrained_model/model.safetensors"
fi
"""


def _retrain(tmp_path: Path, **env: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    for tool in TOOLS:
        p = bin_dir / tool
        p.write_text(STAND_IN)
        p.chmod(p.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "commands.log"
    log.unlink(missing_ok=True)
    run_env = {**os.environ, "BIN": str(bin_dir), "R": str(tmp_path / "run"), "LOG": str(log), **env}
    proc = subprocess.run(["bash", str(SCRIPT)], env=run_env, capture_output=True, text=True, timeout=60)
    return proc, log.read_text().splitlines() if log.exists() else []


def _tools(commands: list[str]) -> list[str]:
    return [c.split()[0] + (" dagger" if "lerobot_refertrack.data.dagger" in c else "") for c in commands]


def test_from_nothing_runs_data_first_then_each_round_on_the_last_checkpoint(tmp_path: Path) -> None:
    proc, cmds = _retrain(tmp_path, DAGGER_ROUNDS="2", INSTRUCTION_SETS="")
    assert proc.returncode == 0, proc.stderr
    assert _tools(cmds) == [
        "refertrack-collect", "refertrack-referqa", "refertrack-mix", "lerobot-train",
        "python dagger", "refertrack-mix", "lerobot-train",
        "python dagger", "refertrack-mix", "lerobot-train",
    ]  # fmt: skip
    run = tmp_path / "run"
    assert f"--aggregate {run}/nav " in cmds[4] and f"--aggregate {run}/dagger1_agg " in cmds[7]
    assert f"--policy.path={run}/train1/checkpoints/last/pretrained_model" in cmds[9]


def test_close_starts_and_alike_qa_reach_every_mix(tmp_path: Path) -> None:
    proc, cmds = _retrain(tmp_path, DAGGER_ROUNDS="1", INSTRUCTION_SETS="", CLOSE_EPISODES="6", QA_ALIKE_IMAGES="9")
    assert proc.returncode == 0, proc.stderr
    assert _tools(cmds) == [
        "refertrack-collect", "refertrack-collect", "lerobot-edit-dataset", "refertrack-referqa", "refertrack-referqa",
        "refertrack-mix", "lerobot-train", "python dagger", "refertrack-mix", "lerobot-train",
    ]  # fmt: skip
    run = tmp_path / "run"
    assert f"--output {run}/close --num_episodes 6 " in cmds[1] and "--start_distance_m 0.7,1.1 " in cmds[1]
    assert (
        f"--operation.roots ['{run}/nav', '{run}/close'] --new_repo_id local/nav_close --new_root {run}/nav_close"
        in cmds[2]
    )
    assert f"--output {run}/qa_alike --num_images 9 " in cmds[4] and "--alike_prob 0.7" in cmds[4]
    assert f"--nav {run}/nav_close --qa {run}/qa {run}/qa_alike --output {run}/mix0 " in cmds[5]
    assert f"--aggregate {run}/nav_close " in cmds[7]
    assert f"--nav {run}/dagger1_agg --qa {run}/qa {run}/qa_alike --output {run}/mix1 " in cmds[8]


def test_first_round_goes_on_from_the_run_on_disk(tmp_path: Path) -> None:
    proc, _ = _retrain(tmp_path, DAGGER_ROUNDS="1", INSTRUCTION_SETS="")
    assert proc.returncode == 0, proc.stderr
    run = tmp_path / "run"
    (run / "dagger2.parts").mkdir()  # what a stopped round 2 leaves; it must be made anew
    proc, cmds = _retrain(tmp_path, FIRST_ROUND="2", DAGGER_ROUNDS="3", INSTRUCTION_SETS="")
    assert proc.returncode == 0, proc.stderr
    assert _tools(cmds) == ["python dagger", "refertrack-mix", "lerobot-train"] * 2
    assert f"--policy_path {run}/train1/checkpoints/last/pretrained_model " in cmds[0]
    assert f"--aggregate {run}/dagger1_agg " in cmds[0] and "--seed_start 200000 " in cmds[0]
    assert f"--nav {run}/dagger2_agg " in cmds[1] and f"--output_dir={run}/train2" in cmds[2]
    assert not (run / "dagger2.parts").exists()


def test_first_round_refuses_a_missing_checkpoint_or_a_round_past_the_last(tmp_path: Path) -> None:
    proc, _ = _retrain(tmp_path, DAGGER_ROUNDS="1", INSTRUCTION_SETS="")
    assert proc.returncode == 0, proc.stderr
    (tmp_path / "run" / "train1").rename(tmp_path / "run" / "train1_moved")
    for first, rounds, message in [
        ("2", "3", f"FIRST_ROUND=2 needs {tmp_path}/run/train1/checkpoints/last/pretrained_model: not found"),
        ("4", "3", "FIRST_ROUND=4 > DAGGER_ROUNDS=3"),
    ]:
        proc, cmds = _retrain(tmp_path, FIRST_ROUND=first, DAGGER_ROUNDS=rounds, INSTRUCTION_SETS="")
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr
        assert cmds == []
