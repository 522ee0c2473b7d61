"""refertrack-bench agree: the per-mode agreement table from closed-loop steps, and one short run end to end."""

import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack.bench import agree

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


def _step(episode, shown, mode, pwz, owz, dx=0.0, stalled=False, mwz=0.0, steered=False):
    return dict(
        episode=episode,
        shown=shown,
        box_dx=dx,
        mode=mode,
        policy_vx=1.0,
        policy_wz=pwz,
        oracle_vx=0.5,
        oracle_wz=owz,
        measured_wz=mwz,
        stalled=stalled,
        steered=steered,
    )


def test_summarize_splits_by_sight_and_mode():
    rng = np.random.default_rng(0)
    steps = []
    for _ in range(40):  # pursue in view: the policy follows the oracle, which turns towards the box
        dx = rng.uniform(-0.4, 0.4)
        steps.append(_step(0, True, "pursue", -2.0 * dx + 0.01 * rng.normal(), -2.0 * dx, dx))
    for _ in range(20):  # path out of view: the policy turns the other way, and is held on 10 of these steps
        w = rng.uniform(-1.5, 1.5)
        steps.append(_step(1, False, "path", -w, w, stalled=len(steps) % 2 == 0, steered=len(steps) % 4 == 0))
    out = agree.summarize(steps, {0: True, 1: False})
    rows = {(r["target"], r["mode"]): r for r in out["modes"]}
    seen, hidden = rows[("in the catalog", "pursue")], rows[("not in the catalog", "path")]
    assert seen["share"] == 1.0 and seen["steps"] == 40 and seen["corr_wz"] > 0.99
    assert seen["corr_oracle_wz_box"] < -0.99
    assert hidden["corr_wz"] < -0.99 and np.isnan(hidden["corr_oracle_wz_box"]) and hidden["vx_gap"] == 0.5
    assert seen["steered"] == 0.0 and hidden["steered"] == 0.25  # the share of steps the steering changed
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


def test_the_yaw_law_separates_turning_to_the_target_from_copying_the_base():
    rng = np.random.default_rng(1)
    steps = []
    for _ in range(60):  # the oracle turns 2.5 rad/s per rad of bearing; the policy copies half the base's turn
        dx, mwz = rng.uniform(-0.4, 0.4), rng.uniform(-1.0, 1.0)
        bearing = -dx * np.radians(90.0)  # positive to the left
        steps.append(_step(0, True, "pursue", 0.5 * mwz + 0.6 * bearing + 0.1, 2.5 * bearing, dx, mwz=mwz))
    steps.append(_step(0, False, "pursue", 9.0, -9.0, mwz=3.0))  # not shown: left out of the fit
    steps.append(_step(0, True, "path", 9.0, -9.0, 0.3, mwz=3.0))  # another mode: left out of the fit
    laws = agree.summarize(steps, {0: True})["yaw_law"]
    policy, oracle = laws["policy"], laws["oracle"]
    assert policy["steps"] == oracle["steps"] == 60
    assert policy["g"] == pytest.approx(0.6) and policy["a"] == pytest.approx(0.5) and policy["c"] == pytest.approx(0.1)
    assert oracle["g"] == pytest.approx(2.5) and oracle["a"] == pytest.approx(0.0, abs=1e-9)
    assert policy["r2"] == pytest.approx(1.0)
    assert "| policy | 0.60 | 0.50 | 0.10 | 1.00 | 60 |  |" in agree.format_tables(agree.summarize(steps, {0: True}))
    few = agree.yaw_law(np.ones(2), np.ones(2), np.ones(2))
    assert few["steps"] == 2 and np.isnan(few["g"])  # too few steps to fit: NaN, not a number made up


def test_with_several_plans_each_plan_and_the_oracle_nearest_get_a_yaw_law():
    rng = np.random.default_rng(2)
    steps = []
    for i in range(60):  # plan 0 turns 0.5 per rad of bearing, plan 1 the oracle's 2.5; plan 0 is sent 2 steps in 3
        dx, mwz = rng.uniform(-0.4, 0.4), rng.uniform(-1.0, 1.0)
        bearing = -dx * np.radians(90.0)
        plans = [0.5 * bearing, 2.5 * bearing + 0.01]
        sent = 0 if i % 3 else 1
        step = _step(0, True, "pursue", plans[sent], 2.5 * bearing, dx, mwz=mwz)
        steps.append(step | {"plan_wz": plans, "plan_sent": sent})
    result = agree.summarize(steps, {0: True})
    laws = result["yaw_law"]
    assert laws["plan 0"]["g"] == pytest.approx(0.5) and laws["plan 1"]["g"] == pytest.approx(2.5)
    assert laws["plan 0"]["sent"] == pytest.approx(40 / 60) and laws["plan 1"]["sent"] == pytest.approx(20 / 60)
    assert laws["the plan nearest the oracle's"]["g"] == pytest.approx(2.5)
    assert "| plan 1 | 2.50 | 0.00 | 0.01 | 1.00 | 60 | 0.33 |" in agree.format_tables(result)


def test_a_short_run_and_bad_config(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "ckpt", num_slots=4, image_size=64)
    out = agree.run(agree.AgreeConfig(f"{ckpt}@fallback_stop=false", "DT", episodes=1, image_size=64, max_steps=15))
    assert sum(r["steps"] for r in out["modes"]) == 15  # every step of the capped episode, in one row or another
    assert {r["mode"] for r in out["modes"]} <= {"pursue", "path", "hold", "backup", "unstick", "end_go", "end_hold"}
    assert set(out["yaw_law"]) == {"policy", "oracle", "plan 0"}  # plan 0: the planner's own command
    multi = write_tiny_checkpoint(tmp_path / "multi", num_slots=4, image_size=64, planner_modes=2)
    out = agree.run(agree.AgreeConfig(f"{multi}@fallback_stop=false", "DT", episodes=1, image_size=64, max_steps=15))
    assert set(out["yaw_law"]) == {"policy", "oracle", "plan 0", "plan 1", "the plan nearest the oracle's"}
    with pytest.raises(ValueError, match="need split STT, DT or AT"):
        agree.AgreeConfig(str(ckpt), "XX")
    with pytest.raises(ValueError, match="got the baseline 'ibvs'"):
        agree.run(agree.AgreeConfig("ibvs", "STT", episodes=1, image_size=64, max_steps=2))
    with pytest.raises(ValueError, match="unknown switch 'speed'"):
        agree.run(agree.AgreeConfig(f"{ckpt}@speed=2", "STT", episodes=1, image_size=64, max_steps=2))


def test_the_plan_recorded_as_sent_is_the_one_sent():
    import torch
    from refertrack_testlib import episode, stream_obs, tiny_config

    from lerobot_refertrack.policy import RefertrackPolicy
    from lerobot_refertrack.policy.planner import first_command

    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(planner_modes=3)).eval()
    ep = episode(0, 2, 2, 4)  # two envs, as stream_obs's two instructions; env 0 is recorded

    def columns() -> dict:
        policy.reset()
        with torch.no_grad():
            policy.select_action(stream_obs(ep, 0))
        return agree._plan_columns(policy)

    cfg, cols = policy.config, columns()
    out = policy.last_output
    commands = first_command(out["plans"][0], cfg.dt, cfg.waypoint_steps, cfg.command_horizon)  # (K, 3)
    assert cols["plan_sent"] == int(out["plan_scores"][0].argmax())
    assert cols["plan_wz"] == pytest.approx(commands[:, 2].tolist())
    cfg.planner_send = 2
    assert columns()["plan_sent"] == 2
    single = RefertrackPolicy(tiny_config()).eval()  # one plan: plan 0, always sent, its own command
    single.reset()
    with torch.no_grad():
        single.select_action(stream_obs(ep, 0))
    wz = first_command(single.last_output["waypoints"][0], cfg.dt, cfg.waypoint_steps, cfg.command_horizon)[2]
    assert agree._plan_columns(single) == {"plan_wz": [pytest.approx(float(wz))], "plan_sent": 0}
