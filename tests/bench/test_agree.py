"""refertrack-bench agree: the per-mode agreement table from closed-loop steps, and one short run end to end."""

import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack.bench import agree

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


def _step(episode, shown, mode, pwz, owz, dx=0.0, stalled=False):
    return dict(
        episode=episode,
        shown=shown,
        box_dx=dx,
        mode=mode,
        policy_vx=1.0,
        policy_wz=pwz,
        oracle_vx=0.5,
        oracle_wz=owz,
        stalled=stalled,
    )


def test_summarize_splits_by_sight_and_mode():
    rng = np.random.default_rng(0)
    steps = []
    for _ in range(40):  # pursue in view: the policy follows the oracle, which turns towards the box
        dx = rng.uniform(-0.4, 0.4)
        steps.append(_step(0, True, "pursue", -2.0 * dx + 0.01 * rng.normal(), -2.0 * dx, dx))
    for _ in range(20):  # path out of view: the policy turns the other way, and is held on 10 of these steps
        w = rng.uniform(-1.5, 1.5)
        steps.append(_step(1, False, "path", -w, w, stalled=len(steps) % 2 == 0))
    out = agree.summarize(steps, {0: True, 1: False})
    rows = {(r["target"], r["mode"]): r for r in out["modes"]}
    seen, hidden = rows[("in the catalog", "pursue")], rows[("not in the catalog", "path")]
    assert seen["share"] == 1.0 and seen["steps"] == 40 and seen["corr_wz"] > 0.99
    assert seen["corr_oracle_wz_box"] < -0.99
    assert hidden["corr_wz"] < -0.99 and np.isnan(hidden["corr_oracle_wz_box"]) and hidden["vx_gap"] == 0.5
    stalled = {r["episodes"]: r for r in out["stalled"]}
    assert stalled["succeeded"]["stalled_share"] == 0.0 and stalled["failed"]["stalled_share"] == 0.5
    assert "| not in the catalog | path | 1.00 | 20 |" in agree.format_tables(out)
    with pytest.raises(ValueError, match="no steps"):
        agree.summarize([], {})


def test_free_space_errors_stand_beside_a_per_column_constant():
    rng = np.random.default_rng(0)
    label = rng.uniform(0.0, 4.0, size=(50, 16))
    good = agree.free_space_errors(label + rng.normal(0, 0.1, size=label.shape), label)
    assert good["mae_m"] < 0.2 < good["mean_column_mae_m"] and good["corr"] > 0.95 and good["steps"] == 50
    blind = agree.free_space_errors(np.broadcast_to(label.mean(0), label.shape), label)
    assert blind["mae_m"] == pytest.approx(blind["mean_column_mae_m"])


def test_a_checkpoint_with_the_free_space_head_is_scored_on_it(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "ckpt", num_slots=4, image_size=64, aux_free_space_loss_weight=1.0)
    out = agree.run(agree.AgreeConfig(f"{ckpt}@fallback_stop=false", "STT", episodes=1, image_size=64, max_steps=8))
    assert out["free_space"]["the head"]["steps"] == 8 and out["free_space"]["the head"]["mae_m"] >= 0
    assert "| the head |" in agree.format_tables(out) and "the floor scan" not in out["free_space"]
    spec = f"{ckpt}@fallback_stop=false@steer_free_space=floor"
    out = agree.run(agree.AgreeConfig(spec, "STT", episodes=1, image_size=64, max_steps=8))
    assert set(out["free_space"]) == {"the head", "the floor scan"}  # both scans the policy has, scored
    assert out["free_space"]["the floor scan"]["steps"] == 8 and "| the floor scan |" in agree.format_tables(out)


def test_a_short_run_and_bad_config(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "ckpt", num_slots=4, image_size=64)
    out = agree.run(agree.AgreeConfig(f"{ckpt}@fallback_stop=false", "DT", episodes=1, image_size=64, max_steps=15))
    assert sum(r["steps"] for r in out["modes"]) == 15  # every step of the capped episode, in one row or another
    assert {r["mode"] for r in out["modes"]} <= {"pursue", "path", "hold", "backup", "unstick", "end_go", "end_hold"}
    with pytest.raises(ValueError, match="need split STT, DT or AT"):
        agree.AgreeConfig(str(ckpt), "XX")
    with pytest.raises(ValueError, match="got the baseline 'ibvs'"):
        agree.run(agree.AgreeConfig("ibvs", "STT", episodes=1, image_size=64, max_steps=2))
    with pytest.raises(ValueError, match="unknown switch 'speed'"):
        agree.run(agree.AgreeConfig(f"{ckpt}@speed=2", "STT", episodes=1, image_size=64, max_steps=2))
