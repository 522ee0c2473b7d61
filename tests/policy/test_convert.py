"""refertrack-convert on a synthetic reference checkpoint (tiny sizes, keys and shapes of the fact sheet)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from reference_checkpoint import HISTORY, IMG, K, reference_state_dict, write_reference_folder
from safetensors import safe_open

from lerobot_refertrack import schema
from lerobot_refertrack.convert.cli import main
from lerobot_refertrack.convert.keymap import ConversionError, map_key
from lerobot_refertrack.policy import RefertrackPolicy


def _convert(tmp_path, state=None, **container):
    src = write_reference_folder(tmp_path / "src", state, **container)
    out = tmp_path / "out"
    rc = main(["--src", str(src), "--out", str(out), "--base-config", str(src / "base_config.json")])
    return rc, out


def test_converts_loads_and_runs_a_streaming_step(tmp_path):
    rc, out = _convert(tmp_path)
    assert rc == 0
    for name in ("model.safetensors", "config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (out / name).is_file(), name
    card = (out / "README.md").read_text()
    assert "SYNTH-PEDES" in card and "non-commercial" in card and "not bundled" in card
    with safe_open(out / "model.safetensors", "pt") as f:
        keys = list(f.keys())
    assert keys and not [k for k in keys if k.startswith("vision.encoder.")]  # no SigLIP / DINOv3 weights

    policy = RefertrackPolicy.from_pretrained(out)
    cfg = policy.config
    assert (cfg.preset, cfg.history_len, cfg.num_slots, cfg.token_vocabulary) == ("paper", HISTORY + 1, K, "reference")
    assert tuple(cfg.waypoint_scale) == (0.535, 0.535, 1.572)  # from model_config.json, not the alpha_task buffer
    ref = reference_state_dict()
    sd = policy.state_dict()
    assert torch.equal(sd["tvi.base"], ref["tvi.base_emb.weight"][0])
    assert torch.equal(sd["p_bbox.1.weight"], ref["tvi.bbox_proj.1.weight"])  # the LayerNorm after the first Linear
    assert torch.equal(sd["tvi.angle_mlp.3.weight"], ref["tvi.yaw_proj.3.weight"])
    assert torch.equal(sd["tvi.time_mlp.0.weight"], ref["tvi.time_proj.0.weight"])
    assert torch.equal(sd["vision.projector.1.weight"], ref["proj.net.1.weight"])
    assert torch.equal(sd["planner.net.5.weight"], ref["planner.mlp.5.weight"])
    assert torch.equal(sd["act_token"], ref["act_token"]) and torch.equal(sd["null_bbox_emb"], ref["null_bbox_emb"])
    assert torch.equal(sd["llm.model.embed_tokens.weight"], ref["llm.model.embed_tokens.weight"])
    assert torch.equal(sd["llm.model.layers.1.mlp.down_proj.weight"], ref["llm.model.layers.1.mlp.down_proj.weight"])

    pre = PolicyProcessorPipeline.from_pretrained(out, "policy_preprocessor.json")
    gen = torch.Generator().manual_seed(1)
    policy.reset()
    for _ in range(3):
        obs = {
            schema.IMAGE_KEY: torch.rand(3, IMG, IMG, generator=gen),
            schema.STATE_KEY: torch.zeros(3),
            schema.CATALOG_BOXES_KEY: torch.tensor([[0.1, 0.2, 0.3, 0.8], [0.5, 0.1, 0.7, 0.9]]).numpy(),
            "task": "Follow the person wearing a red top.",
        }
        act = policy.select_action(pre(obs))
        assert act.shape == (1, 3) and torch.isfinite(act).all()
        slot = int(policy.last_output["slot"])
        assert slot in (0, 1, K)  # a valid slot or <NO_EXIST>, never a padding row
    assert policy.memory.steps == 3


def test_a_converted_checkpoint_serves_frames(tmp_path):
    """refertrack-serve's runtime loads the converted folder by path and answers frames (catalog from HOG)."""
    from lerobot_refertrack.serve.runtime import Runtime

    rc, out = _convert(tmp_path)
    assert rc == 0
    rt = Runtime(str(out), detector="hog")
    assert rt.config.token_vocabulary == "reference" and rt.num_slots == K
    session = rt.new_session("Follow the person wearing a red top.")
    rgb = torch.Generator().manual_seed(2)
    for step in (1, 2):
        frame = (torch.rand(IMG, IMG, 3, generator=rgb) * 255).to(torch.uint8).numpy()
        reply = rt.step(session, frame)
        assert reply["step"] == step and reply["memory_steps"] == step
        assert torch.tensor(reply["waypoints"]).shape == (rt.config.num_waypoints, 3)
        assert set(reply["command"]) == set(schema.ACTION_NAMES)
        assert 0 <= reply["slot"] <= K and reply["no_exist"] == (reply["slot"] == K)


def test_a_converted_checkpoint_runs_in_lerobot_rollout_from_pixels(tmp_path):
    """With a detector in --base-config, the converted folder runs in LeRobot's own control loop on the sim robot."""
    src = write_reference_folder(tmp_path / "src", None)
    base = json.loads((src / "base_config.json").read_text()) | {"detector": "hog"}
    (tmp_path / "base.json").write_text(json.dumps(base))
    out = tmp_path / "out"
    assert main(["--src", str(src), "--out", str(out), "--base-config", str(tmp_path / "base.json")]) == 0
    metrics = tmp_path / "episodes.jsonl"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-rollout"),
        "--robot.type=evt_track_robot",
        f"--robot.image_size={IMG * 2}",
        "--robot.max_episode_steps=3",
        f"--robot.metrics_path={metrics}",
        f"--policy.path={out}",
        "--task=Follow the person wearing a red top.",
        "--duration=5",
        "--fps=10",
        "--device=cpu",
        "--play_sounds=false",
    ]
    env = dict(
        os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]) + os.pathsep + os.environ.get("PYTHONPATH", "")
    )
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    episodes = [json.loads(line) for line in metrics.read_text().splitlines()]
    assert episodes and episodes[0]["steps"] >= 1


def test_a_missing_key_is_named(tmp_path, capsys):
    state = reference_state_dict()
    del state["tvi.time_proj.1.bias"]
    rc, _ = _convert(tmp_path, state)
    err = capsys.readouterr().err
    assert rc == 1 and "missing keys" in err and "tvi.time_mlp.1.bias" in err


def test_an_extra_key_is_named(tmp_path, capsys):
    state = reference_state_dict() | {"tvi.angle_bias": torch.zeros(3)}
    rc, _ = _convert(tmp_path, state)
    err = capsys.readouterr().err
    assert rc == 1 and "extra keys" in err and "tvi.angle_bias" in err


def test_a_wrong_shape_is_named(tmp_path, capsys):
    state = reference_state_dict()
    state["planner.mlp.5.weight"] = torch.zeros(12, state["planner.mlp.5.weight"].shape[1])  # 4 waypoints, not 8
    rc, _ = _convert(tmp_path, state)
    err = capsys.readouterr().err
    assert rc == 1 and "planner.mlp.5.weight" in err and "(12, 64)" in err and "(24, 64)" in err


def test_the_pickle_is_read_weights_only(tmp_path, capsys):
    rc, _ = _convert(tmp_path, extra=ConversionError("an arbitrary object"))
    err = capsys.readouterr().err
    assert rc == 1 and "weights_only=True" in err


def test_model_config_values_it_cannot_reproduce_fail(tmp_path, capsys):
    src = write_reference_folder(tmp_path / "src")
    mc = json.loads((src / "model_config.json").read_text())
    (src / "model_config.json").write_text(json.dumps(mc | {"view_list": ["forward", "left"]}))
    rc = main(["--src", str(src), "--out", str(tmp_path / "o"), "--base-config", str(src / "base_config.json")])
    assert rc == 1 and "view_list" in capsys.readouterr().err
    (src / "model_config.json").unlink()
    rc = main(["--src", str(src), "--out", str(tmp_path / "o"), "--base-config", str(src / "base_config.json")])
    assert rc == 1 and "model_config.json not found" in capsys.readouterr().err


def test_bad_arguments_exit_2(tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["--src", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0


def test_key_map_follows_the_fact_sheet():
    assert map_key("tvi.bbox_proj.3.weight") == "p_bbox.3.weight"
    assert map_key("tvi.yaw_proj.0.bias") == "tvi.angle_mlp.0.bias"
    assert map_key("proj.net.0.weight") == "vision.projector.0.weight"
    assert map_key("planner.mlp.5.bias") == "planner.net.5.bias"
    assert map_key("llm.lm_head.weight") == "llm.lm_head.weight"
    assert map_key("alpha_task") is None
    with pytest.raises(ConversionError, match="proj.extra"):
        map_key("proj.extra")
