"""``refertrack-bench size``: memory and FLOPs of one training step at real size, computed from the configs.

Nothing is run or downloaded: parameter counts come from the policy built on the meta device (``base_weights=
"random"``, the packaged base configs), sequence length from ``SequenceLayout``, and FLOPs and activation bytes from
the formulas below (dense matmul FLOPs = 2 x multiply-adds; backward = 2 x forward for the trained LLM; gradient
checkpointing adds one more LLM forward; frozen encoders run forward only, without saved activations).

Activations of one decoder layer per token, as autograd saves them under bf16 autocast with float32 master weights
(so a float32 residual stream): the two RMSNorms' float32 inputs (2 x 4D) and bf16 outputs (2 x 2D), q/k before and
after their head RMSNorm and RoPE (4 x 2(Hq+Hkv) + 2 x 2(Hq+Hkv) bytes ... see ``llm_layer_bytes_per_token``), v, the
attention output, and the SwiGLU MLP's gate, up, silu(gate) and product (4 x 2F). With checkpointing a layer keeps
only its float32 input (4D) and one layer at a time is recomputed in full. Attention is FlashAttention-style (no L^2
matrix kept). Step time is FLOPs / (peak x MFU), an estimate, with both numbers set in ``SizeConfig``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import torch

GIB = 2**30


@dataclasses.dataclass
class SizeConfig:
    preset: str = "paper"  # policy preset sized (the real size; tiny has no base configs)
    global_batch: int = 256  # the paper's batch (summed over GPUs)
    micro_batch: int = 32  # per-GPU batch of configs/train_paper.json and train_paper_1gpu.json
    steps: int = 20000  # optimizer steps of those configs
    gpu_memory_gib: float = 79.6  # one H100 80GB (81559 MiB)
    usable_fraction: float = 0.90  # of it, for tensors (the allocator, CUDA context and fragmentation take the rest)
    peak_tflops: float = 989.0  # H100 SXM dense bf16 peak
    mfu: float = 0.35  # assumed model-FLOPs utilization for the step-time estimate (not measured)
    dino: str = ""  # DINO id to size instead of the preset's (e.g. facebook/dinov3-vits16-pretrain-lvd1689m)


def _policy_on_meta(preset: str, dino: str):
    from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy

    kw = {"dino_name_or_path": dino} if dino else {}
    cfg = RefertrackConfig(preset=preset, base_weights="random", device="cpu", **kw)
    with torch.device("meta"):
        policy = RefertrackPolicy(cfg)
    return cfg, policy


def vit_forward_flops(cfg, image_size: int) -> tuple[float, int]:
    """One frame through a ViT (HF config): (FLOPs, tokens)."""
    tokens = (image_size // cfg.patch_size) ** 2 + 1 + int(getattr(cfg, "num_register_tokens", 0) or 0)
    d = cfg.hidden_size
    ff = getattr(cfg, "intermediate_size", None) or int(d * getattr(cfg, "mlp_ratio", 4))
    patch = 2 * tokens * 3 * cfg.patch_size**2 * d
    per_layer = 2 * tokens * (4 * d * d + 2 * d * ff) + 2 * 2 * tokens * tokens * d
    return float(patch + cfg.num_hidden_layers * per_layer), tokens


def llm_forward_flops(cfg, seq: int, lm_tokens: int) -> float:
    """One sample of ``seq`` tokens through the decoder (+ the LM head on ``lm_tokens`` positions)."""
    d, ff, hd = cfg.hidden_size, cfg.intermediate_size, cfg.head_dim
    hq, hkv = cfg.num_attention_heads * hd, cfg.num_key_value_heads * hd
    proj = 2 * seq * (d * hq + 2 * d * hkv + hq * d + 3 * d * ff)
    attn = 2 * 2 * seq * seq * hq  # QK^T and AV over the full (masked, not causal-skipped) length
    return float(cfg.num_hidden_layers * (proj + attn) + 2 * lm_tokens * d * cfg.vocab_size)


def llm_layer_bytes_per_token(cfg) -> int:
    """Bytes autograd keeps per token in one decoder layer (bf16 autocast, float32 residual stream)."""
    d, ff, hd = cfg.hidden_size, cfg.intermediate_size, cfg.head_dim
    hq, hkv = cfg.num_attention_heads * hd, cfg.num_key_value_heads * hd
    norms = 2 * (4 * d + 2 * d)  # input_layernorm, post_attention_layernorm: float32 in, bf16 out
    qk = 4 * (hq + hkv) + 2 * (hq + hkv) + 2 * (hq + hkv)  # q/k proj out (fp32 into the head norm), normed, RoPE'd
    v_attn = 2 * hkv + 2 * hq + 4 * cfg.num_attention_heads  # v, attention output, logsumexp
    mlp = 4 * 2 * ff  # gate, up, silu(gate), silu(gate) * up
    return norms + qk + v_attn + mlp


def size_table(sc: SizeConfig) -> dict:
    from lerobot_refertrack.policy.base_configs import base_config

    cfg, policy = _policy_on_meta(sc.preset, sc.dino)
    llm_cfg = base_config(cfg.llm_name_or_path)
    sig_cfg, dino_cfg = base_config(cfg.siglip_name_or_path), base_config(cfg.dino_name_or_path)
    trainable = sum(p.numel() for p in policy.parameters() if p.requires_grad)
    frozen = sum(p.numel() for p in policy.parameters() if not p.requires_grad)
    frozen_bytes = sum(p.numel() * p.element_size() for p in policy.parameters() if not p.requires_grad)
    seq = policy.layout.length + 3  # pass 1 + the three answer tokens, one teacher-forced pass
    frames = cfg.history_len  # frames encoded per sample without the cache

    sig_f, sig_t = vit_forward_flops(sig_cfg, cfg.image_size)
    dino_f, dino_t = vit_forward_flops(dino_cfg, cfg.image_size)
    vision_fwd = frames * (sig_f + dino_f)
    llm_fwd = llm_forward_flops(llm_cfg, seq, lm_tokens=2)
    llm_train = 3 * llm_fwd  # forward + backward (2x)
    llm_train_ckpt = 4 * llm_fwd  # + the recompute
    small = 6 * (trainable - sum(p.numel() for n, p in policy.named_parameters() if n.startswith("llm.")))

    llm_params = sum(p.numel() for n, p in policy.named_parameters() if n.startswith("llm.") and p.requires_grad)
    # fp32 weights, fp32 grads, AdamW m and v (fused: no step temporaries); frozen weights at model_dtype. Without
    # checkpointing, autocast also keeps bf16 copies of the LLM weights from the forward through the backward (with
    # it, the policy turns autocast's weight cache off: one layer's copies at a time)
    autocast_copies = 2 * llm_params if cfg.dtype != "float32" else 0
    states = trainable * (4 + 4 + 8) + frozen_bytes
    layer_b = llm_layer_bytes_per_token(llm_cfg)
    n_layers, d = llm_cfg.num_hidden_layers, llm_cfg.hidden_size
    act = n_layers * seq * layer_b  # per sample, no checkpointing
    act_ckpt = n_layers * seq * 4 * d + seq * layer_b  # per sample: float32 layer inputs + one layer recomputed
    c = policy.vision.encoder.out_dim
    grid = cfg.image_size // sig_cfg.patch_size
    # per sample without the cache: frames fp32, ViT hidden states of the largest layer (bf16), fp32 feature grids
    vision_transient = frames * (3 * cfg.image_size**2 * 4 + 2 * sig_t * 4 * sig_cfg.hidden_size + 4 * c * grid * grid)
    cache_per_sample = 4 * c * (cfg.fine_grid**2 + (frames - 1) * cfg.coarse_grid**2)

    budget = sc.gpu_memory_gib * GIB * sc.usable_fraction - states
    micro = max(0, int(budget // act_ckpt)) if budget > 0 else 0
    micro_pow2 = 2 ** int(math.log2(micro)) if micro >= 1 else 0
    step_flops_cache = sc.global_batch * (llm_train_ckpt + small)
    step_flops_live = sc.global_batch * (llm_train + small + vision_fwd)
    return {
        "preset": sc.preset,
        "llm": cfg.llm_name_or_path,
        "siglip": cfg.siglip_name_or_path,
        "dino": cfg.dino_name_or_path,
        "sequence_tokens": seq,
        "frames_per_sample": frames,
        "trainable_params": trainable,
        "frozen_params": frozen,
        "states_gib": states / GIB,
        "autocast_copies_gib": autocast_copies / GIB,
        "act_per_sample_gib": act / GIB,
        "act_per_sample_ckpt_gib": act_ckpt / GIB,
        "vision_transient_per_sample_gib": vision_transient / GIB,
        "cache_read_per_sample_mib": cache_per_sample / 2**20,
        "vision_fwd_tflops_per_sample": vision_fwd / 1e12,
        "llm_train_tflops_per_sample": llm_train / 1e12,
        "llm_train_ckpt_tflops_per_sample": llm_train_ckpt / 1e12,
        "step_pflops_live": step_flops_live / 1e15,
        "step_pflops_cache_ckpt": step_flops_cache / 1e15,
        "vision_share_live": sc.global_batch * vision_fwd / step_flops_live,
        "max_micro_batch_80gb_ckpt": micro,
        "micro_batch_pow2": micro_pow2,
        "accumulation_for_global_batch": math.ceil(sc.global_batch / micro_pow2) if micro_pow2 else None,
        "est_step_s_1gpu_cache_ckpt": step_flops_cache / (sc.peak_tflops * 1e12 * sc.mfu),
        "est_step_s_8gpu_cache_ckpt": step_flops_cache / (8 * sc.peak_tflops * 1e12 * sc.mfu),
        "micro_batch": sc.micro_batch,
        "micro_batch_states_plus_act_gib": (states + sc.micro_batch * act_ckpt) / GIB,
        "est_run_h_1gpu": sc.steps
        * step_flops_cache
        * sc.micro_batch
        / sc.global_batch
        / (sc.peak_tflops * 1e12 * sc.mfu)
        / 3600,
        "steps": sc.steps,
        "gpu_memory_gib": sc.gpu_memory_gib,
        "assumed_peak_tflops": sc.peak_tflops,
        "assumed_mfu": sc.mfu,
    }


def markdown(r: dict) -> str:
    g = "GiB"
    rows = [
        ("parameters trained / frozen", f"{r['trainable_params'] / 1e9:.2f}B / {r['frozen_params'] / 1e9:.2f}B"),
        ("weights + grads + AdamW (fp32 master) + frozen encoders", f"{r['states_gib']:.1f} {g}"),
        ("autocast's bf16 LLM weight copies (without checkpointing)", f"{r['autocast_copies_gib']:.1f} {g}"),
        ("tokens per sample (one teacher-forced pass)", f"{r['sequence_tokens']}"),
        ("LLM activations per sample", f"{r['act_per_sample_gib']:.2f} {g}"),
        ("LLM activations per sample, gradient checkpointing", f"{r['act_per_sample_ckpt_gib']:.3f} {g}"),
        ("vision tensors per sample without the cache (transient)", f"{r['vision_transient_per_sample_gib']:.2f} {g}"),
        ("cached features read per sample", f"{r['cache_read_per_sample_mib']:.2f} MiB"),
        ("FLOPs per sample: frozen encoders, H frames", f"{r['vision_fwd_tflops_per_sample']:.2f} T"),
        ("FLOPs per sample: LLM forward + backward", f"{r['llm_train_tflops_per_sample']:.2f} T"),
        ("FLOPs per step (batch 256), frames encoded", f"{r['step_pflops_live']:.2f} P"),
        ("FLOPs per step (batch 256), cache + checkpointing", f"{r['step_pflops_cache_ckpt']:.2f} P"),
        ("encoders' share of a step without the cache", f"{100 * r['vision_share_live']:.0f}%"),
        (
            f"largest micro-batch on one {r['gpu_memory_gib']:.1f} GiB GPU (cache + ckpt)",
            f"{r['max_micro_batch_80gb_ckpt']}",
        ),
        (
            "est. step time at batch 256, 1 / 8 GPUs (cache + ckpt)",
            f"{r['est_step_s_1gpu_cache_ckpt']:.1f} s / {r['est_step_s_8gpu_cache_ckpt']:.1f} s "
            f"(at {r['assumed_mfu']:.0%} of {r['assumed_peak_tflops']:.0f} TFLOPS, assumed)",
        ),
        (
            f"one GPU at batch {r['micro_batch']}: memory / {r['steps']} steps",
            f"{r['micro_batch_states_plus_act_gib']:.1f} {g} / {r['est_run_h_1gpu']:.1f} h (same assumption)",
        ),
    ]
    head = f"{r['llm']} + {r['siglip']} + {r['dino']}, H={r['frames_per_sample']}"
    return "\n".join([f"| {head} | |", "|---|---|", *[f"| {a} | {b} |" for a, b in rows]])


def main(argv: list[str] | None = None) -> None:
    d = SizeConfig()
    p = argparse.ArgumentParser(prog="refertrack-bench size", description=__doc__.split("\n")[0])
    p.add_argument("--global-batch", type=int, default=d.global_batch)
    p.add_argument("--gpu-memory-gib", type=float, default=d.gpu_memory_gib)
    p.add_argument("--mfu", type=float, default=d.mfu)
    p.add_argument("--dino", default=d.dino, help="size another DINO (an id of policy/base_configs.py or a folder)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON instead of a table")
    a = p.parse_args(argv)
    if a.global_batch < 1 or not 0 < a.mfu <= 1 or a.gpu_memory_gib <= 0:
        p.error(f"need --global-batch >= 1, 0 < --mfu <= 1, --gpu-memory-gib > 0; got {a.global_batch}, {a.mfu}")
    sc = dataclasses.replace(d, global_batch=a.global_batch, gpu_memory_gib=a.gpu_memory_gib, mfu=a.mfu, dino=a.dino)
    r = size_table(sc)
    print(json.dumps(r, indent=1) if a.json else markdown(r))


if __name__ == "__main__":
    main()
