"""The real-size numbers' sources: the packaged base configs, the size table, the one-GPU config, and
``refertrack-bench gpu`` / ``refertrack-bench cache`` run at tiny size on the CPU."""

from __future__ import annotations

import json
from pathlib import Path

import draccus
import pytest
import torch
from lerobot.configs.train import TrainPipelineConfig

from lerobot_refertrack.bench import gpu as bench_gpu
from lerobot_refertrack.bench.cache import CacheBenchConfig
from lerobot_refertrack.bench.cache import run as run_cache_bench
from lerobot_refertrack.bench.size import SizeConfig, size_table
from lerobot_refertrack.bench.size import main as size_main
from lerobot_refertrack.policy.base_configs import PACKAGED, base_config

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize(
    ("name", "millions"),
    [
        ("Qwen/Qwen3-4B", 4022),  # the model card: 4.0B
        ("google/siglip-so400m-patch14-384", 428),  # the vision tower with its pooling head (so400m: ~400M)
        ("facebook/dinov2-small", 22),  # ViT-S/14: 21M + registers-free head
        ("facebook/dinov3-vits16-pretrain-lvd1689m", 22),  # ViT-S/16: 21M
    ],
)
def test_packaged_base_configs_have_the_published_sizes(name, millions):
    from transformers import AutoModel, AutoModelForCausalLM

    cfg = base_config(name)
    with torch.device("meta"):
        model = (AutoModelForCausalLM if cfg.model_type == "qwen3" else AutoModel).from_config(cfg)
    assert round(sum(p.numel() for p in model.parameters()) / 1e6) == millions
    assert set(PACKAGED) >= {name}


def test_unknown_base_id_is_named():
    with pytest.raises(ValueError, match="no architecture config for 'org/nope'"):
        base_config("org/nope")


def test_size_table_matches_the_paper_setup(capsys):
    size_main([])
    assert "FLOPs per step (batch 256), frames encoded | 7.64 P" in capsys.readouterr().out
    r = size_table(SizeConfig())
    assert r["sequence_tokens"] == 334 and r["frames_per_sample"] == 32  # the paper's H=31 history + the current
    assert 4.0e9 < r["trainable_params"] < 4.2e9
    assert 7.0 < r["step_pflops_live"] < 8.0  # ~7.6e15 FLOPs a step at batch 256 when every frame is encoded
    assert r["vision_share_live"] > 0.6 and r["step_pflops_cache_ckpt"] < r["step_pflops_live"] / 2
    assert r["act_per_sample_ckpt_gib"] < r["act_per_sample_gib"] / 5
    assert 60 < r["states_gib"] < 80 and r["max_micro_batch_80gb_ckpt"] >= 1


def test_paper_configs_fit_the_memory_table():
    r = size_table(SizeConfig())
    one = draccus.parse(TrainPipelineConfig, config_path=CONFIGS / "train_paper_1gpu.json", args=[])
    assert one.policy.dtype == "bfloat16" and one.policy.gradient_checkpointing and one.policy.feature_cache
    assert one.batch_size <= r["max_micro_batch_80gb_ckpt"]
    multi = draccus.parse(TrainPipelineConfig, config_path=CONFIGS / "train_paper.json", args=[])
    assert multi.batch_size * 8 == 256 and multi.batch_size <= r["max_micro_batch_80gb_ckpt"]  # 8 x 80 GB, DDP


def _bench_gpu_tiny(tmp_path, dtype: str) -> dict:
    out = tmp_path / "gpu.json"
    bench_gpu.main(
        [
            "--preset",
            "tiny",
            "--device",
            "cpu",
            "--dtype",
            dtype,
            "--stream-steps",
            "2",
            "--warmup",
            "1",
            "--micro-batches",
            "1,2",
            "--train-steps",
            "1",
            "--out",
            str(out),
        ]  # fmt: skip
    )
    r = json.loads(out.read_text())
    assert [(t["micro_batch"], t["features"], t["fits"]) for t in r["train"]] == [
        (1, "cache", True),
        (2, "cache", True),
        (1, "live", True),
    ]
    assert all(t["step_s"] > 0 and t["peak_gib"] > 0 for t in r["train"])
    assert [s["mode"] for s in r["stream"]] == ["stream", "no-kv"]
    assert all(s["step_ms"] > 0 and s["pass1_ms"] > 0 and s["pass2_ms"] > 0 for s in r["stream"])
    assert r["dtype"] == dtype and r["history_len"] == 8 and r["stream_hz"] > 0
    return r


def test_bench_gpu_runs_at_tiny_size_on_the_cpu(tmp_path, capsys):
    _bench_gpu_tiny(tmp_path, "float32")  # float32: bf16 matmuls are emulated (slow) on this CPU
    assert "policy alone" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_gpu_runs_at_tiny_size_on_the_cpu_bf16(tmp_path):
    """The exact code a GPU runs: bf16 autocast in training, the LLM cast to bf16 for streaming."""
    _bench_gpu_tiny(tmp_path, "bfloat16")


def test_bench_gpu_bad_arguments_exit_2():
    for bad in (["--micro-batches", "4,2"], ["--micro-batches", "a"], ["--stream-steps", "0"], ["--device", "cuda:7"]):
        if bad[0] == "--device" and torch.cuda.is_available():
            continue
        with pytest.raises(SystemExit) as e:
            bench_gpu.main(["--preset", "tiny", *bad])
        assert e.value.code == 2


def test_bench_cache_small(tmp_path):
    bc = CacheBenchConfig(
        image_size=64, num_slots=4, history_len=4, episodes=2, frames_per_episode=6, batch_size=2, steps=2
    )
    r = run_cache_bench(bc, tmp_path)
    assert r["cache_frames"] == 12 and r["live"]["samples"] == r["cache"]["samples"] == 4
    assert r["ratio"] > 0 and r["cache"]["samples_per_s"] > 0
