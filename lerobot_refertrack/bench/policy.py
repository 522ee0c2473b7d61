"""``refertrack-bench policy``: per-step latency of streaming inference, and what each part costs.

For each history length H it runs the same policy, weights shared, in three modes:
- ``stream``: the default (each frame encoded once, history tokens reused, pass 2 on pass 1's KV cache);
- ``no-kv``: pass 2 recomputes prefix + 3 tokens (``use_kv_cache=False``);
- ``recompute``: every step re-encodes the H-1 history frames (``recompute_history=True``).
It prints a markdown table: ms per step, the vision share, the LLM time of pass 1 (prefill) and pass 2, and each
mode's ratio to ``stream``. Vision ms per step must stay flat in H for ``stream``.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import torch
from tqdm import tqdm

from lerobot_refertrack import schema


@dataclasses.dataclass
class BenchConfig:
    preset: str = "tiny"  # policy preset
    steps: int = 30  # timed steps per mode
    warmup: int = 3  # untimed steps first
    batch: int = 1  # envs stepped together
    histories: tuple[int, ...] = (4, 16)  # H values to compare
    threads: int = 1  # torch CPU threads
    valid_slots: int = 5  # real rows in each random catalog
    device: str = "cpu"  # torch device


class _Timer:
    """Wall time of each call of a module, via forward pre/post hooks (synchronized on CUDA)."""

    def __init__(self, module: torch.nn.Module, device: str):
        self.calls: list[float] = []
        self.device = device
        self._h = [module.register_forward_pre_hook(self._pre), module.register_forward_hook(self._post)]

    def _sync(self) -> None:
        if self.device.startswith("cuda"):
            torch.cuda.synchronize()

    def _pre(self, *_):
        self._sync()
        self._t = time.perf_counter()

    def _post(self, *_):
        self._sync()
        self.calls.append(time.perf_counter() - self._t)

    def remove(self) -> None:
        for h in self._h:
            h.remove()


def _make_policy(bc: BenchConfig, history: int, **overrides):
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy

    cfg = RefertrackConfig(preset=bc.preset, device=bc.device, history_len=history, **overrides)
    s, k = cfg.image_size, cfg.num_slots
    cfg.input_features = {
        schema.IMAGE_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, s, s)),
        schema.CATALOG_BOXES_KEY: PolicyFeature(type=FeatureType.STATE, shape=(k, 4)),
        schema.CATALOG_VALID_KEY: PolicyFeature(type=FeatureType.STATE, shape=(k,)),
    }
    cfg.output_features = {schema.ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(3,))}
    return RefertrackPolicy(cfg).to(bc.device).eval()


def _observations(bc: BenchConfig, cfg, n: int) -> list[dict]:
    gen = torch.Generator().manual_seed(0)
    out = []
    for _ in range(n):
        k, s = cfg.num_slots, cfg.image_size
        xy = torch.rand(bc.batch, k, 2, generator=gen) * 0.6
        boxes = torch.cat([xy, xy + 0.1 + 0.3 * torch.rand(bc.batch, k, 2, generator=gen)], -1)
        valid = torch.zeros(bc.batch, k)
        valid[:, : bc.valid_slots] = 1
        out.append(
            {
                schema.IMAGE_KEY: torch.rand(bc.batch, 3, s, s, generator=gen).to(bc.device),
                schema.CATALOG_BOXES_KEY: (boxes * valid.unsqueeze(-1)).to(bc.device),
                schema.CATALOG_VALID_KEY: valid.to(bc.device),
                schema.TASK_KEY: ["Follow the person wearing a red t-shirt and blue pants."] * bc.batch,
            }
        )
    return out


def _run_mode(policy, obs: list[dict], bc: BenchConfig, desc: str) -> dict[str, float]:
    vis = _Timer(policy.vision.encoder, bc.device)
    llm = _Timer(policy.llm.model, bc.device)
    policy.reset()
    for o in obs[: bc.warmup]:
        policy.select_action(o)
    vis.calls.clear()
    llm.calls.clear()
    total = 0.0
    for o in tqdm(obs[bc.warmup :], desc=desc, leave=False):
        t0 = time.perf_counter()
        policy.select_action(o)
        if bc.device.startswith("cuda"):
            torch.cuda.synchronize()
        total += time.perf_counter() - t0
    vis.remove()
    llm.remove()
    n = bc.steps
    per_llm = len(llm.calls) // n
    return {
        "step_ms": 1e3 * total / n,
        "vision_ms": 1e3 * sum(vis.calls) / n,
        "pass1_ms": 1e3 * sum(llm.calls[0::per_llm]) / n,
        "pass2_ms": 1e3 * sum(llm.calls[1::per_llm]) / n if per_llm > 1 else 0.0,
    }


def run(bc: BenchConfig) -> list[dict]:
    torch.set_num_threads(bc.threads)
    rows = []
    for h in bc.histories:
        base = _make_policy(bc, h)
        obs = _observations(bc, base.config, bc.warmup + bc.steps)
        modes = {
            "stream": base,
            "no-kv": _make_policy(bc, h, use_kv_cache=False),
            "recompute": _make_policy(bc, h, recompute_history=True),
        }
        for name, pol in modes.items():
            if pol is not base:
                pol.load_state_dict(base.state_dict())
            with torch.no_grad():
                r = _run_mode(pol, obs, bc, f"H={h} {name}")
            rows.append({"H": h, "mode": name, "seq_len": base.layout.length + 3, **r})
        ref = next(r for r in rows if r["H"] == h and r["mode"] == "stream")
        for r in rows:
            if r["H"] == h:
                r["ratio"] = r["step_ms"] / ref["step_ms"]
    return rows


def table(rows: list[dict], bc: BenchConfig) -> str:
    lines = [
        f"refertrack-bench policy: preset={bc.preset}, batch={bc.batch}, {bc.steps} steps, {bc.threads} thread(s), "
        f"device={bc.device} ({platform.processor() or platform.machine()}, torch {torch.__version__})",
        "",
        "| H | mode | tokens | ms/step | vision ms | vision share | LLM pass 1 ms | LLM pass 2 ms | x stream |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['H']} | {r['mode']} | {r['seq_len']} | {r['step_ms']:.1f} | {r['vision_ms']:.1f} | "
            f"{100 * r['vision_ms'] / r['step_ms']:.0f}% | {r['pass1_ms']:.1f} | {r['pass2_ms']:.1f} | "
            f"{r['ratio']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="refertrack-bench policy", description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default=BenchConfig.preset, choices=["tiny", "paper"])
    ap.add_argument("--steps", type=int, default=BenchConfig.steps)
    ap.add_argument("--batch", type=int, default=BenchConfig.batch)
    ap.add_argument("--histories", default=",".join(map(str, BenchConfig.histories)), help="comma-separated H values")
    ap.add_argument("--threads", type=int, default=BenchConfig.threads)
    ap.add_argument("--device", default=BenchConfig.device)
    a = ap.parse_args(argv)
    if a.steps < 1:
        raise SystemExit(f"--steps must be >= 1, got {a.steps}")
    histories = tuple(int(x) for x in a.histories.split(","))
    bc = BenchConfig(
        preset=a.preset, steps=a.steps, batch=a.batch, histories=histories, threads=a.threads, device=a.device
    )
    print(table(run(bc), bc))


if __name__ == "__main__":
    main()
