"""The checkpoints committed under checkpoints/: small, loadable offline, and evaluated by refertrack-eval as is."""

import json
from pathlib import Path

import pytest

from lerobot_refertrack.sim import evaluate

ROOT = Path(__file__).parent.parent / "checkpoints"
CKPTS = {  # label in eval/episodes.jsonl
    "round4": ROOT / "refertrack_tiny_v3",
    "r7_round3": ROOT / "refertrack_tiny_v4",
    "s30_ftJ_go": ROOT / "refertrack_tiny_v5",
}
OVERRIDES = {"s30_ftJ_go": "@fallback_stop=false"}  # the eval's method spec past the folder (its eval/config.json)
MAX_FOLDER_BYTES = 20 * 1024 * 1024  # issue 9: the checkpoints/ folder stays under 20 MB
each = pytest.mark.parametrize("label", sorted(CKPTS))


def test_checkpoints_folder_is_small():
    total = sum(f.stat().st_size for f in ROOT.rglob("*") if f.is_file())
    assert total < MAX_FOLDER_BYTES, f"checkpoints/ holds {total} bytes, over {MAX_FOLDER_BYTES}"


@each
def test_has_a_card_with_its_commands(label):
    card = (CKPTS[label] / "README.md").read_text()
    assert "lerobot-train --config_path=configs/train_tiny.json" in card  # the command that made it


@each
def test_loads_offline_and_acts(label):
    from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy

    policy = RefertrackPolicy.from_pretrained(str(CKPTS[label]))
    cfg = policy.config
    assert (cfg.preset, cfg.num_slots, cfg.image_size) == ("tiny", 8, 128)


@each
def test_refertrack_eval_runs_it(tmp_path, label):
    out = tmp_path / "finals.json"
    evaluate.main(
        [
            "--policy-path", str(CKPTS[label]), "--splits", "STT", "--image-size", "128", "--n-episodes", "1",
            "--batch-size", "1", "--episode-length", "6", "--output", str(out),
        ]
    )  # fmt: skip
    (episode,) = json.loads(out.read_text())["STT"]["episodes"]
    assert 1 <= episode["steps"] <= 6


@pytest.mark.slow
@each
def test_reproduces_its_first_readme_episodes(tmp_path, label):
    """The first 4 STT val episodes end as the README's run recorded them (eval/episodes.jsonl, same seeds)."""
    from lerobot_refertrack.bench import eval as bench_eval

    recorded = [json.loads(line) for line in (CKPTS[label] / "eval" / "episodes.jsonl").read_text().splitlines()]
    want = {e["seed"]: e for e in recorded if e["split"] == "STT" and e["method"] == label}
    spec = f"{label}={CKPTS[label]}{OVERRIDES.get(label, '')}"
    cfg = bench_eval.EvalConfig(
        methods=[spec], splits=["STT"], n_episodes=4, image_size=128, num_slots=8, videos=0,
        out=str(tmp_path / "out"),
    )  # fmt: skip
    rows = bench_eval.run(cfg)
    assert len(rows) == 4
    for e in rows:
        w = want[e["seed"]]
        assert (e["sr"], e["end_reason"]) == (w["sr"], w["end_reason"])
        assert abs(e["steps"] - w["steps"]) <= max(3, w["steps"] // 10)  # thread-count float noise may shift a step
