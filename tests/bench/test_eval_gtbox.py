"""The ablation "TVBI from ground-truth boxes" at evaluation: refertrack-eval --tvbi-boxes and bench eval's @gtbox."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.bench import eval as bench_eval
from lerobot_refertrack.sim import evaluate

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("gtbox") / "ckpt", num_slots=4, image_size=64)


def test_method_spelling(ckpt):
    assert bench_eval.split_gtbox(f"t={ckpt}@gtbox") == (f"t={ckpt}", "ground_truth")
    assert bench_eval.split_gtbox("ibvs") == ("ibvs", "referred")
    assert bench_eval.parse_method_spec(f"t={ckpt}@gtbox") == ("t", str(ckpt), "ground_truth", {})
    assert bench_eval.parse_method_spec(f"{ckpt}@gtbox") == ("ckpt_gtbox", str(ckpt), "ground_truth", {})
    assert bench_eval.parse_method_spec(str(ckpt)) == ("ckpt", str(ckpt), "referred", {})
    with pytest.raises(ValueError, match="@ suffixes are for checkpoints"):
        bench_eval.parse_method_spec("ibvs@gtbox")
    with pytest.raises(SystemExit) as err:
        bench_eval.parse_args(["--methods", "oracle@gtbox"])
    assert err.value.code == 2


def test_evaluation_switches_of_a_loaded_checkpoint(ckpt):
    spec = f"{ckpt}@gtbox@command_horizon=4@fallback_stop=false"
    name, path, tvbi, switches = bench_eval.parse_method_spec(spec)
    assert (name, path, tvbi) == ("ckpt_gtbox_command_horizon4_fallback_stopfalse", str(ckpt), "ground_truth")
    assert switches == {"command_horizon": 4, "fallback_stop": False}
    method = bench_eval.make_method(f"h4={ckpt}@command_horizon=4@fallback_stop=false", "cpu")
    cfg = method.runner.policy.config
    assert (method.name, cfg.command_horizon, cfg.fallback_stop) == ("h4", 4, False)
    assert bench_eval.make_method(str(ckpt), "cpu").runner.policy.config.command_horizon == 1
    stall = bench_eval.make_method(f"s={ckpt}@stall_backout_steps=4", "cpu").runner.policy.config
    assert stall.stall_recovery().backout_steps == 4
    with pytest.raises(ValueError, match="detect_steps >= 1"):  # the stall fields are checked after the override
        bench_eval.make_method(f"{ckpt}@stall_backout_steps=4@stall_detect_steps=0", "cpu")
    for bad, msg in (
        (f"{ckpt}@speed=2", "unknown switch 'speed'"),
        (f"{ckpt}@fallback_stop=maybe", "bad value 'maybe' for fallback_stop"),
        (f"{ckpt}@command_horizon=four", "bad value 'four' for command_horizon"),
        ("zero@command_horizon=2", "@ suffixes are for checkpoints"),
    ):
        with pytest.raises(ValueError, match=msg):
            bench_eval.parse_method_spec(bad)
    with pytest.raises(ValueError, match="command_horizon must be one of the waypoint steps"):
        bench_eval.make_method(f"{ckpt}@command_horizon=99", "cpu")
    with pytest.raises(ValueError, match="fallback_turn_rate must be >= 0"):  # checked after the override too
        bench_eval.make_method(f"{ckpt}@fallback_turn_rate=-1", "cpu")


def test_refertrack_eval_refuses_bad_combinations(capsys):
    for argv, msg in (
        (["--baseline", "ibvs", "--tvbi-boxes", "ground_truth"], "is a policy switch"),
        (["--policy-path", "x", "--tvbi-boxes", "ground_truth", "--pixel-detector", "hog"], "cannot be combined"),
        (["--policy-path", "x", "--tvbi-boxes", "oracle"], "invalid choice: 'oracle'"),
    ):
        with pytest.raises(SystemExit) as err:
            evaluate.parse_args(argv)
        assert err.value.code == 2
        assert msg in capsys.readouterr().err
    args = evaluate.parse_args(["--policy-path", "x", "--tvbi-boxes", "ground_truth"])
    assert args.method == "policy (TVBI from gt boxes)"


def test_refertrack_eval_runs_the_ablation_and_feeds_the_env_box(ckpt, tmp_path, monkeypatch):
    from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy

    pushed, seen = [], []
    orig = RefertrackPolicy.select_action

    def spy(self, batch):
        seen.append(batch[schema.TARGET_BOX_KEY].detach().cpu().clone())  # (B, 4) what the env exposed
        out = orig(self, batch)
        pushed.append((self.config.tvbi_boxes, self.memory.boxes[:, -1].detach().cpu().clone()))
        return out

    monkeypatch.setattr(RefertrackPolicy, "select_action", spy)
    out = tmp_path / "finals.json"
    evaluate.main(
        [
            "--policy-path", str(ckpt), "--splits", "DT", "--image-size", "64", "--n-episodes", "2",
            "--batch-size", "2", "--episode-length", "8", "--tvbi-boxes", "ground_truth", "--output", str(out),
        ]
    )  # fmt: skip
    payload = json.loads(out.read_text())
    assert len(payload["DT"]["episodes"]) == 2
    assert all(1 <= e["steps"] <= 8 for e in payload["DT"]["episodes"])
    assert pushed and all(mode == "ground_truth" for mode, _ in pushed)
    for box, (_, fifo_newest) in zip(seen, pushed):
        assert np.array_equal(box.numpy(), fifo_newest.numpy())  # the FIFO holds the env's target box
    assert any(b.abs().sum() > 0 for b in seen)  # the target was in the catalog at some step


def test_bench_eval_runs_a_plain_and_a_gtbox_checkpoint(ckpt, tmp_path):
    cfg = bench_eval.EvalConfig(
        methods=[f"plain={ckpt}", f"gt={ckpt}@gtbox", f"ref={ckpt}@refer_from=ground_truth"],
        splits=["DT"],
        n_episodes=1,
        image_size=64,
        num_slots=4,
        episode_length=8,
        batch_size=1,
        videos=0,
        out=str(tmp_path / "out"),
    )
    assert bench_eval.make_method(f"gt={ckpt}@gtbox", "cpu").runner.policy.config.tvbi_boxes == "ground_truth"
    rows = bench_eval.run(cfg)  # gt and ref raise without the env's target box: running proves it was exposed
    assert [r["method"] for r in rows] == ["plain", "gt", "ref"]
    assert all(1 <= r["steps"] <= 8 for r in rows)
    ref = rows[-1]  # handed the target's row: it refers to the target whenever it is shown, never to anyone else
    assert ref["referred_distractor"] == 0 and ref["none_target_shown"] == 0 and ref["referred_target"] > 0
    table = (Path(cfg.out) / "table.md").read_text()
    assert "| plain |" in table and "| gt |" in table and "| ref |" in table
