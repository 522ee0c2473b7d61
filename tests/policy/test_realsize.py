"""Real-size training and deployment switches, on same-class tiny models: LeRobot's ``dtype`` (autocast, float32
master weights), gradient checkpointing, the paper's waypoint loss, and an offline ``from_pretrained``."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from refertrack_testlib import IMG, INSTRUCTIONS, by_path_config, episode, save_base_models, tiny_config, window_batch
from safetensors import safe_open

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy, make_refertrack_pre_post_processors
from lerobot_refertrack.policy.tokenizer import encode_instructions

K, H, M = 4, 3, 4


def _batch(seed: int = 0) -> dict:
    ep = episode(seed, H + 1, 2, K)
    return window_batch(ep, H, H, ep["slots"], M, INSTRUCTIONS)


def test_bf16_autocast_keeps_float32_master_weights(tmp_path):
    torch.manual_seed(0)
    save_base_models(tmp_path)
    cfg = by_path_config(tmp_path, num_slots=K, history_len=H, num_waypoints=M, dtype="bfloat16")
    cfg.model_dtype = "bfloat16"
    policy = RefertrackPolicy(cfg).train()
    assert all(p.dtype == torch.float32 for p in policy.parameters() if p.requires_grad)
    assert all(p.dtype == torch.bfloat16 for p in policy.vision.encoder.parameters())  # frozen: stored at model_dtype
    w = policy.llm.model.layers[0].mlp.down_proj.weight
    with torch.no_grad():
        w[0, 0] = 0.01
    seen = []
    policy.llm.model.layers[0].mlp.down_proj.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    loss, _ = policy.forward(_batch())
    assert seen == [torch.bfloat16]  # the LLM's matmuls ran under bf16 autocast
    loss.backward()
    assert w.grad is not None and w.grad[0, 0] != 0
    opt = torch.optim.AdamW([w], lr=1e-5, weight_decay=0.0)
    opt.step()
    assert w[0, 0].item() != 0.01 and abs(w[0, 0].item() - 0.01) < 2e-5  # one lr-sized Adam step landed
    # the same update on a bf16 weight rounds to nothing: what pure-bf16 training did before
    assert (torch.tensor(0.01, dtype=torch.bfloat16) - 1e-5).item() == torch.tensor(0.01, dtype=torch.bfloat16).item()


def test_float32_dtype_runs_without_autocast(tmp_path):
    save_base_models(tmp_path)
    policy = RefertrackPolicy(by_path_config(tmp_path, num_slots=K, history_len=H, num_waypoints=M)).train()
    assert policy.config.dtype == "float32"  # the tiny preset's value
    seen = []
    policy.llm.model.layers[0].mlp.down_proj.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    policy.forward(_batch())
    assert seen == [torch.float32]


def test_gradient_checkpointing_same_loss_and_grads_and_recomputes():
    torch.manual_seed(0)
    plain = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M)).train()
    ckpt = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, gradient_checkpointing=True))
    ckpt.load_state_dict(plain.state_dict())
    ckpt.train()
    assert ckpt.llm.model.gradient_checkpointing and not plain.llm.model.gradient_checkpointing
    calls = {"plain": 0, "ckpt": 0}
    for name, pol in (("plain", plain), ("ckpt", ckpt)):  # counts the MLP's runs (module hooks skip a recompute)
        mlp = pol.llm.model.layers[0].mlp
        mlp.forward = lambda *a, _f=mlp.forward, n=name, **k: (calls.__setitem__(n, calls[n] + 1), _f(*a, **k))[1]
    batch = _batch()
    losses = []
    for pol in (plain, ckpt):
        loss, _ = pol.forward(batch)
        loss.backward()
        losses.append(loss.item())
    assert losses[0] == pytest.approx(losses[1], rel=1e-6)
    assert calls == {"plain": 1, "ckpt": 2}  # the checkpointed layer ran again in backward
    g0, g1 = plain.llm.model.layers[0].mlp.up_proj.weight.grad, ckpt.llm.model.layers[0].mlp.up_proj.weight.grad
    torch.testing.assert_close(g0, g1, rtol=1e-5, atol=1e-7)


def test_waypoint_loss_sums_the_three_axes():
    torch.manual_seed(0)
    summed = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M)).eval()
    mean = RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, waypoint_loss_reduction="mean"))
    mean.load_state_dict(summed.state_dict())
    mean.eval()
    batch = _batch()
    a, b = summed.forward(batch)[1]["loss_waypoint"], mean.forward(batch)[1]["loss_waypoint"]
    assert a == pytest.approx(3 * b, rel=1e-5)


def test_bad_dtype_and_cache_settings_are_named():
    with pytest.raises(ValueError, match="dtype must be one of"):
        tiny_config(dtype="bf16")
    with pytest.raises(ValueError, match="feature_cache.*frozen encoders"):
        tiny_config(feature_cache="/tmp/x")  # the tiny CNN trains
    with pytest.raises(ValueError, match="waypoint_loss_reduction"):
        tiny_config(waypoint_loss_reduction="max")


# ---------------------------------------------------------------- offline from_pretrained

_LOAD = textwrap.dedent(
    """
    import sys, torch
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot_refertrack.policy import RefertrackPolicy
    folder, obs_file, out_file, threads = sys.argv[1:5]
    torch.set_num_threads(int(threads))  # the parent's: on AVX-512 CPUs 1 and 2 threads differ in the last bits
    policy = RefertrackPolicy.from_pretrained(folder)
    pre = PolicyProcessorPipeline.from_pretrained(folder, "policy_preprocessor.json")
    policy.reset()
    acts = [policy.select_action(pre(o)) for o in torch.load(obs_file)]
    torch.save(torch.stack(acts), out_file)
    """
)


def _observations(n: int = 3) -> list[dict]:
    gen = torch.Generator().manual_seed(1)
    out = []
    for _ in range(n):
        xy = torch.rand(3, 2, generator=gen) * 0.5
        out.append(
            {
                schema.IMAGE_KEY: torch.rand(3, IMG, IMG, generator=gen),
                schema.CATALOG_BOXES_KEY: torch.cat([xy, xy + 0.3], dim=1),
                "task": INSTRUCTIONS[0],
            }
        )
    return out


def _save_and_reload_offline(policy, cfg, folder: Path, tmp: Path, on_saved=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Actions before saving, and after loading in a fresh process with an empty HF cache and HF_HUB_OFFLINE=1."""
    pre, post = make_refertrack_pre_post_processors(cfg)
    obs = _observations()
    policy.eval().reset()
    with torch.no_grad():
        before = torch.stack([policy.select_action(pre(dict(o))) for o in obs])
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    torch.save(obs, tmp / "obs.pt")
    if on_saved is not None:
        on_saved()
    empty = tmp / "empty_hf_home"
    empty.mkdir()
    env = {**os.environ, "HF_HOME": str(empty), "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(empty / "lerobot")}
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _LOAD,
            str(folder),
            str(tmp / "obs.pt"),
            str(tmp / "after.pt"),
            str(torch.get_num_threads()),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not any(empty.rglob("*.safetensors")), "something was fetched into the empty cache"
    return before, torch.load(tmp / "after.pt")


def test_tiny_preset_loads_from_the_folder_alone(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config(num_slots=K, history_len=H, num_waypoints=M)
    before, after = _save_and_reload_offline(RefertrackPolicy(cfg), cfg, tmp_path / "ckpt", tmp_path)
    assert torch.equal(before, after)


def test_paper_class_build_loads_offline_with_only_the_encoders(tmp_path):
    torch.manual_seed(0)
    base = tmp_path / "base"
    save_base_models(base)
    cfg = by_path_config(base, num_slots=K, history_len=H, num_waypoints=M)
    policy = RefertrackPolicy(cfg)
    folder = tmp_path / "ckpt"
    # after saving, the base LLM and its tokenizer are gone: only the encoders stay, at their local path
    before, after = _save_and_reload_offline(
        policy, cfg, folder, tmp_path, on_saved=lambda: (base / "llm").rename(tmp_path / "llm_gone")
    )
    assert torch.equal(before, after)
    assert (folder / "llm" / "config.json").is_file() and (folder / "tokenizer").is_dir()
    assert (folder / "siglip_config" / "config.json").is_file() and (folder / "dino_config" / "config.json").is_file()
    with safe_open(folder / "model.safetensors", "pt") as f:
        keys = list(f.keys())
    assert any(k.startswith("llm.") for k in keys) and any(k.startswith("vision.projector") for k in keys)
    assert not any(k.startswith("vision.encoder.") for k in keys)  # frozen pretrained encoders are not bundled
    pipe = json.loads((folder / "policy_preprocessor.json").read_text())
    step = next(s for s in pipe["steps"] if s.get("registry_name") == "refertrack_instruction_processor")
    with safe_open(folder / step["state_file"], "pt") as f:
        assert "tokenizer_file.tokenizer.json" in list(f.keys())
    # the reloaded preprocessor tokenizes like the original (here too: the base tokenizer's folder is gone)
    pre = PolicyProcessorPipeline.from_pretrained(folder, "policy_preprocessor.json")
    ids = pre(dict(_observations(1)[0]))["observation.language.tokens"]
    expected, _ = encode_instructions(policy.tokenizer, [INSTRUCTIONS[0]], cfg.max_instruction_tokens)
    assert torch.equal(ids, expected) and (expected != policy.tokenizer.pad_token_id).any()


def test_checkpointed_bf16_training_does_not_cache_weight_copies():
    """With checkpointing, autocast's weight cache is off in training (no bf16 LLM copy lives through the backward);
    at inference it stays on."""
    policy = RefertrackPolicy(
        tiny_config(num_slots=K, history_len=H, num_waypoints=M, dtype="bfloat16", gradient_checkpointing=True)
    )
    seen = []
    policy.llm.model.register_forward_pre_hook(lambda *a: seen.append(torch.is_autocast_cache_enabled()))
    policy.train().forward(_batch())
    policy.eval().reset()
    ep = episode(0, 1, 2, K)
    policy.select_action(
        {schema.IMAGE_KEY: ep["images"][0], schema.CATALOG_BOXES_KEY: ep["boxes"][0], schema.TASK_KEY: INSTRUCTIONS}
    )
    assert seen[0] is False and seen[-1] is True
