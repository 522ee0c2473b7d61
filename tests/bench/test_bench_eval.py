"""refertrack-bench eval: its pure pieces, then one short run of baselines and a tiny random checkpoint."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack.bench import eval as bench_eval
from lerobot_refertrack.sim.metrics import BenchResult

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


def test_failure_kind_order():
    kind = bench_eval.failure_kind
    assert kind({"sr": 1.0, "end_reason": "collision"}, True, 50, 10) is None
    assert kind({"sr": 0.0, "end_reason": "collision"}, False, 50, 10) == "collision"
    assert kind({"sr": 0.0, "end_reason": "lost"}, False, 50, 10) == "never_acquired"
    assert kind({"sr": 0.0, "end_reason": "lost"}, True, 11, 10) == "identity_switch"
    assert kind({"sr": 0.0, "end_reason": "lost"}, True, 10, 10) == "lost_in_sight"  # 10 steps is not more than 10
    assert kind({"sr": 0.0, "end_reason": "max_steps"}, True, 0, 10) == "lost_in_sight"
    assert kind({"sr": 0.0, "end_reason": "lost"}, True, 0, 10, walls_at_loss=True) == "lost_behind_walls"


def test_a_loss_is_behind_walls_when_they_hide_the_target_at_its_onset():
    log = bench_eval.EpisodeLog(seed=0, instruction="x")
    asked = []
    walls = iter([True, False])
    for in_catalog in [True, False, False, False, True, False, False, False]:
        log.sight(in_catalog, lambda: asked.append(1) or next(walls), onset_steps=3)
        if len(asked) == 1 and in_catalog is False and log.hidden_run == 3:
            assert log.walls_at_loss  # the first stretch: walls at its third step
    assert len(asked) == 2 and log.hidden_run == 3 and not log.walls_at_loss  # the last stretch: a clear line
    log.sight(True, lambda: True, onset_steps=3)
    assert log.hidden_run == 0 and not log.walls_at_loss


def _state(target_xy, others=(), wall_at=None):
    """A SimState stand-in: the robot at the origin facing +x, a 10 m grid, an optional wall cell, people."""
    from types import SimpleNamespace

    from lerobot_refertrack.sim.state import OccupancyGrid

    occupied = np.zeros((100, 100), dtype=bool)  # 0.1 m cells from (-5, -5)
    if wall_at is not None:
        occupied[int((wall_at[1] + 5) / 0.1), int((wall_at[0] + 5) / 0.1)] = True
    grid = OccupancyGrid(occupied=occupied, resolution=0.1, origin=np.array([-5.0, -5.0]))
    person = lambda xy, t: SimpleNamespace(position=np.array(xy, float), radius=0.25, is_target=t)  # noqa: E731
    humans = (person(target_xy, True), *(person(xy, False) for xy in others))
    return SimpleNamespace(
        robot=SimpleNamespace(position=np.zeros(2), yaw=0.0), target=humans[0], humans=humans, grid=grid
    )


def test_hidden_cause_names_the_first_reason_that_holds():
    cause = bench_eval.hidden_cause
    assert cause(_state((3.0, 0.0)), 90.0) == "unseen"  # straight ahead, nothing between
    assert cause(_state((1.0, 2.0)), 90.0) == "out_of_view"  # 63 degrees left of a 90-degree view
    assert cause(_state((1.0, 2.0)), 150.0) == "unseen"  # inside a wider one
    assert cause(_state((3.0, 0.0), wall_at=(1.5, 0.02)), 90.0) == "walls"
    assert cause(_state((3.0, 0.0), others=[(1.5, 0.1)]), 90.0) == "person"  # a nearer body over its bearing
    assert cause(_state((3.0, 0.0), others=[(4.0, 0.0)]), 90.0) == "unseen"  # behind it, not over it
    assert cause(_state((3.0, 0.0), others=[(1.5, 1.2)]), 90.0) == "unseen"  # nearer but off its bearing
    assert cause(_state((3.0, 0.0), others=[(1.5, 0.1)], wall_at=(1.0, 0.02)), 90.0) == "walls"  # walls first


def test_a_switch_keeps_where_the_target_was_as_its_run_began():
    log = bench_eval.EpisodeLog(seed=0, instruction="x")
    causes = iter(["person", "out_of_view"])
    # target shown, then hidden (cause "person") with a 3-step distractor run: a switch at switch_steps=2
    for in_catalog, who in [(True, "target"), (False, "distractor"), (False, "distractor"), (False, "distractor")]:
        log.sight(in_catalog, lambda: False, onset_steps=5, cause=lambda: next(causes))
        log.refer(who, in_catalog, switch_steps=2)
    assert (log.hidden_cause, log.switch_cause) == ("person", "person")
    # a later hidden run with another cause and another switch: the first switch's cause stays
    for in_catalog, who in [(True, "target"), (False, "distractor"), (False, "distractor"), (False, "distractor")]:
        log.sight(in_catalog, lambda: False, onset_steps=5, cause=lambda: next(causes))
        log.refer(who, in_catalog, switch_steps=2)
    assert (log.hidden_cause, log.switch_cause) == ("out_of_view", "person")
    shown = bench_eval.EpisodeLog(seed=1, instruction="x")
    for _ in range(3):  # a confusion: the run began with the target in the catalog
        shown.sight(True, lambda: False, onset_steps=5, cause=lambda: "unseen")
        shown.refer("distractor", True, switch_steps=2)
    assert shown.switch_cause == "target_shown" and shown.hidden_cause is None


def test_standard_error_and_episode_log():
    assert bench_eval.sr_standard_error(BenchResult(50.0, 0, 0, 100)) == pytest.approx(5.0)
    assert bench_eval.sr_standard_error(BenchResult(100.0, 0, 0, 7)) == 0.0
    log = bench_eval.EpisodeLog(seed=0, instruction="x")
    whos = ["target", "distractor", "distractor", "none", "distractor", "distractor", "distractor", "none"]
    for step, who in enumerate(whos):
        log.refer(who, target_shown=step not in (0, 2))  # in the catalog on every step but the first and third
    assert (log.referred_target, log.referred_distractor, log.referred_none) == (1, 5, 2)
    assert log.none_target_shown == 2  # the two <NO_EXIST> steps with the target in the catalog
    assert log.distractor_target_shown == 4  # a confusion on 4 steps; on step 2 the target was not there
    assert log.max_distractor_run == 3


def test_bad_arguments_name_the_value(tmp_path):
    with pytest.raises(ValueError, match="neither a baseline"):
        bench_eval.parse_method(str(tmp_path / "nothing"))
    assert bench_eval.parse_method("floor=zero") == ("floor", "zero")
    with pytest.raises(ValueError, match="unknown splits"):
        bench_eval.EvalConfig(splits=["XT"])
    with pytest.raises(ValueError, match="instruction set"):
        bench_eval.EvalConfig(instructions="typed")
    for argv in (["--splits", "DT,XX"], ["--methods", f"zero,{tmp_path}"], ["--n-episodes", "0"]):
        with pytest.raises(SystemExit) as err:
            bench_eval.parse_args(argv)
        assert err.value.code == 2


def test_table_states_episodes_and_failures():
    cfg = bench_eval.EvalConfig(splits=["DT"])
    rows = [
        {"method": "a", "split": "DT", "sr": 1.0, "tr": 0.9, "cr": 0.0, "failure": None, "steps": 300},
        {"method": "a", "split": "DT", "sr": 0.0, "tr": 0.1, "cr": 0.0, "failure": "identity_switch", "steps": 100},
    ]
    rows[0]["referred_distractor"], rows[1]["referred_distractor"] = 10, 50
    table = bench_eval.results_table(rows, cfg)
    assert "| a | 50.0 ± 35.4 / 50.0 / 0.0 (n=2) |" in table
    assert "| a | DT | 1 | 0 | 0 | 1 | 0 | 0 | 15.0 |" in table  # 60 distractor steps of 400
    rows[1]["switch_cause"] = "person"
    table = bench_eval.results_table(rows, cfg)
    assert "| a | DT | 0 | 0 | 0 | 1 | 0 |" in table  # the switch episode under "person"
    assert "paired" not in table  # one method: nothing to pair


def test_paired_sr_matches_seeds():
    cfg = bench_eval.EvalConfig(splits=["DT"])
    base = {"split": "DT", "tr": 0.5, "cr": 0.0, "failure": None, "steps": 10}
    a = [1.0, 0.0, 1.0, 0.0]
    b = [1.0, 1.0, 1.0, 0.0, 1.0]  # seed 4 has no partner in a: left out of the pairing
    rows = [{**base, "method": "a", "seed": i, "sr": v} for i, v in enumerate(a)]
    rows += [{**base, "method": "b", "seed": i, "sr": v} for i, v in enumerate(b)]
    mean, se, n = bench_eval.paired_sr(rows, "b", "a", "DT")
    assert (n, mean) == (4, 25.0)  # d = 0, +100, 0, 0
    assert se == pytest.approx(100.0 * 0.5 / 2.0)  # std(d, ddof=1) = 50 points, / sqrt(4)
    assert bench_eval.paired_sr(rows, "b", "a", "AT") is None
    assert "| b | DT | +25.0 ± 25.0 | 4 |" in bench_eval.results_table(rows, cfg)


def test_one_short_run_of_every_kind_of_method(tmp_path):
    # the checkpoint has the free-space head, so its video frames draw the head's bars too
    ckpt = write_tiny_checkpoint(
        tmp_path / "ckpt", num_slots=4, image_size=64, aux_free_space_loss_weight=1.0, free_space_to_planner=True
    )
    cfg = bench_eval.EvalConfig(
        methods=["zero", "ibvs", "oracle", f"rand={ckpt}"],
        splits=["DT"],
        n_episodes=2,
        image_size=64,
        num_slots=4,
        episode_length=20,
        instructions="human",
        videos=1,
        out=str(tmp_path / "out"),
    )
    rows = bench_eval.run(cfg)
    out = Path(cfg.out)
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(lines) == len(rows) == 8
    assert {r["method"] for r in lines} == {"zero", "ibvs", "oracle", "rand"}
    for r in lines:
        assert r["steps"] == r["referred_target"] + r["referred_distractor"] + r["referred_none"]
        assert r["end_reason"] in ("max_steps", "lost", "collision", "route_end")
        assert (r["failure"] is None) == (r["sr"] > 0)
        assert 0 <= r["stalled"] < r["steps"] and r["action_clipped"] >= 0 and r["steered"] == 0  # no steering on
        assert r["hidden_cause"] in (None, *bench_eval.HIDDEN_CAUSES)
        assert (r["switch_cause"] is None) == (r["max_distractor_run"] <= cfg.switch_steps)
    zero = [r for r in lines if r["method"] == "zero"]
    assert all(r["referred_none"] == r["steps"] for r in zero)  # refers to no one
    assert all(r["stalled"] == 0 for r in zero)  # it never drives forward
    # ... while the target stands in its catalog (it starts in view), and a declined step is a "none" step
    assert sum(r["none_target_shown"] for r in zero) > 0
    assert all(0 <= r["none_target_shown"] <= r["referred_none"] for r in lines)
    oracle = [r for r in lines if r["method"] == "oracle"]
    assert sum(r["referred_target"] for r in oracle) >= 0.5 * sum(r["steps"] for r in oracle)
    assert len({r["instruction"] for r in lines if r["seed"] == 0}) == 1  # every method hears the same words
    assert "Follow" not in lines[0]["instruction"]  # the human set, not the generator's capitalised templates
    table = (out / "table.md").read_text()
    assert all(f"| {m} |" in table for m in ("zero", "ibvs", "oracle", "rand")) and "(n=2)" in table
    assert (out / "sr.png").stat().st_size > 1000
    for m in ("zero", "ibvs", "oracle", "rand"):
        assert (out / "videos" / m / "DT_0.mp4").stat().st_size > 0
        assert not (out / "videos" / m / "DT_1.mp4").exists()  # only the first episode is drawn
    assert np.isfinite([r["tr"] for r in lines]).all()
