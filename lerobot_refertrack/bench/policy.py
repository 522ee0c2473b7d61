"""``refertrack-bench policy``: per-step latency of streaming inference, and what each part costs.

For each history length H it runs the same policy, weights shared, in three modes:
- ``stream``: the default (each frame encoded once, history tokens reused, pass 2 on pass 1's KV cache);
- ``no-kv``: pass 2 recomputes prefix + 3 tokens (``use_kv_cache=False``);
- ``recompute``: every step re-encodes the H-1 history frames (``recompute_history=True``).
It prints a markdown table: ms per step, the vision share, the LLM time of pass 1 (prefill) and pass 2, and each
mode's ratio to ``stream``. Vision ms per step must stay flat in H for ``stream``.
"""

from __future__ import annotations

import dataclasses
import platform
import time

import torch
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser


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
    from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy

    cfg = RefertrackConfig(preset=bc.preset, device=bc.device, history_len=history, **overrides)
    cfg.set_camera_catalog_features(state=False)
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


def _median(xs: list[float]) -> float:
    return float(torch.tensor(xs).median()) if xs else 0.0


def _run_modes(policies: dict, obs: list[dict], bc: BenchConfig, h: int) -> dict[str, dict[str, float]]:
    """Steps every mode round-robin (so load from other processes hits all alike); medians over the timed steps."""
    timers = {m: (_Timer(p.vision.encoder, bc.device), _Timer(p.llm.model, bc.device)) for m, p in policies.items()}
    rec = {m: {"step_ms": [], "vision_ms": [], "pass1_ms": [], "pass2_ms": []} for m in policies}
    for p in policies.values():
        p.reset()
    for i, o in enumerate(tqdm(obs, desc=f"H={h}", leave=False)):
        for m, p in policies.items():
            vis, llm = timers[m]
            vis.calls.clear()
            llm.calls.clear()
            t0 = time.perf_counter()
            p.select_action(o)
            if bc.device.startswith("cuda"):
                torch.cuda.synchronize()
            if i < bc.warmup:
                continue
            rec[m]["step_ms"].append(1e3 * (time.perf_counter() - t0))
            rec[m]["vision_ms"].append(1e3 * sum(vis.calls))
            rec[m]["pass1_ms"].append(1e3 * llm.calls[0])
            rec[m]["pass2_ms"].append(1e3 * sum(llm.calls[1:]))
    for vis, llm in timers.values():
        vis.remove()
        llm.remove()
    return {m: {k: _median(v) for k, v in r.items()} for m, r in rec.items()}


def run(bc: BenchConfig) -> list[dict]:
    torch.set_num_threads(bc.threads)
    rows = []
    for h in bc.histories:
        base = _make_policy(bc, h)
        obs = _observations(bc, base.config, bc.warmup + bc.steps)
        policies = {
            "stream": base,
            "no-kv": _make_policy(bc, h, use_kv_cache=False),
            "recompute": _make_policy(bc, h, recompute_history=True),
        }
        for pol in policies.values():
            pol.load_state_dict(base.state_dict())
        with torch.no_grad():
            res = _run_modes(policies, obs, bc, h)
        for name, r in res.items():
            ratio = r["step_ms"] / res["stream"]["step_ms"]
            rows.append({"H": h, "mode": name, "seq_len": base.layout.length + 3, "ratio": ratio, **r})
    return rows


def table(rows: list[dict], bc: BenchConfig) -> str:
    lines = [
        f"refertrack-bench policy: preset={bc.preset}, batch={bc.batch}, {bc.steps} steps, {bc.threads} thread(s), "
        f"device={bc.device} ({platform.processor() or platform.machine()}, torch {torch.__version__})",
        "",
        "Medians over the timed steps; the modes are stepped round-robin on the same observations.",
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


PROBE_COLOURS = {
    "red": (0.85, 0.1, 0.1),
    "blue": (0.1, 0.2, 0.85),
    "green": (0.1, 0.7, 0.2),
    "yellow": (0.9, 0.8, 0.1),
    "purple": (0.55, 0.15, 0.6),
    "orange": (0.95, 0.5, 0.1),
}


@dataclasses.dataclass
class ProbeConfig:
    seconds: float = 90.0  # training wall time per encoder
    batch: int = 16  # training batch
    image_size: int = 64  # probe frames (square)
    num_slots: int = 6  # K (up to K-1 people per image)
    evals: int = 6  # held-out evaluations spread over the training time
    no_exist_rate: float = 0.15  # samples whose named colour is absent
    eval_samples: int = 256  # held-out samples
    lr: float = 2e-3  # AdamW lr for every group


def _probe_batch(pc: ProbeConfig, gen: torch.Generator, n: int) -> dict:
    """Coloured people (bars) on a noisy background; the instruction names the target's top colour."""
    names = list(PROBE_COLOURS)
    k, s = pc.num_slots, pc.image_size
    img = 0.4 + 0.1 * torch.rand(n, 3, s, s, generator=gen)
    boxes, valid = torch.zeros(n, k, 4), torch.zeros(n, k)
    slot = torch.full((n,), k, dtype=torch.long)
    attrs = torch.full((n, len(schema.ATTRIBUTES)), -1, dtype=torch.long)
    tasks = []
    for i in range(n):
        m = int(torch.randint(1, k, (1,), generator=gen))
        cols = torch.randperm(len(names), generator=gen)[: m + 1].tolist()  # the last one may be the absent colour
        rows = torch.randperm(k, generator=gen)[:m].tolist()
        for j, (row, c) in enumerate(zip(rows, cols[:m])):
            x0 = (j + float(torch.rand(1, generator=gen)) * 0.5) / m * 0.9
            w, h = 0.05 + 0.05 * float(torch.rand(1, generator=gen)), 0.2 + 0.3 * float(torch.rand(1, generator=gen))
            y0 = float(torch.rand(1, generator=gen)) * (1 - h)
            boxes[i, row] = torch.tensor([x0, y0, x0 + w, y0 + h])
            valid[i, row] = 1
            px = (boxes[i, row] * s).round().long().tolist()
            img[i, :, px[1] : max(px[3], px[1] + 1), px[0] : max(px[2], px[0] + 1)] = torch.tensor(
                PROBE_COLOURS[names[c]]
            ).view(3, 1, 1)
        absent = float(torch.rand(1, generator=gen)) < pc.no_exist_rate and len(cols) > m
        pick = m if absent else int(torch.randint(0, m, (1,), generator=gen))
        colour = names[cols[pick]]
        if not absent:
            slot[i] = rows[pick]
            attrs[i, 0] = schema.ATTRIBUTES["top_color"].index(colour)
        tasks.append(f"Follow the person wearing a {colour} top.")
    two = lambda x: torch.stack([x, x], dim=1)  # noqa: E731  (H = 2: the frame is its own history)
    return {
        schema.IMAGE_KEY: two(img),
        f"{schema.IMAGE_KEY}_is_pad": torch.tensor([[True, False]]).expand(n, 2),
        schema.CATALOG_BOXES_KEY: two(boxes),
        schema.CATALOG_VALID_KEY: two(valid),
        schema.TARGET_SLOT_KEY: two(slot.unsqueeze(-1)),
        schema.TARGET_BOX_KEY: torch.zeros(n, 2, 4),
        schema.TARGET_ATTRS_KEY: two(attrs),
        schema.ACTION_KEY: torch.zeros(n, 8, 3),
        schema.STATE_KEY: torch.zeros(n, 2, 3),  # a still robot (read by the tiny preset's state_input)
        schema.TASK_KEY: tasks,
    }


def probe_encoders(pc: ProbeConfig, threads: int) -> str:
    """Trains the tiny preset with the CNN and with tiny SigLIP+DINO for the same wall time; held-out refer accuracy."""
    torch.set_num_threads(threads)
    eval_batch = _probe_batch(pc, torch.Generator().manual_seed(123), pc.eval_samples)
    marks = [pc.seconds * (i + 1) / pc.evals for i in range(pc.evals)]
    none_share = float((eval_batch[schema.TARGET_SLOT_KEY][:, -1] == pc.num_slots).float().mean())
    lines = [
        f"encoder probe: tiny preset, {pc.seconds:.0f} s of training each, batch {pc.batch}, {pc.image_size} px, "
        f"K={pc.num_slots}, {threads} thread(s); held-out refer accuracy on {pc.eval_samples} samples "
        f"(NO_EXIST share {100 * none_share:.0f}%)",
        "",
        "| encoder | steps | samples/s | " + " | ".join(f"acc @ {m:.0f} s" for m in marks) + " |",
        "|---|---|---|" + "---|" * len(marks),
    ]
    for backbone in ("cnn", "hf"):
        torch.manual_seed(0)
        policy = _make_policy(
            BenchConfig(),
            2,
            vision_backbone=backbone,
            image_size=pc.image_size,
            num_slots=pc.num_slots,
            tiny_vit_patch_size=8,
            wrong_target_rate=0.0,
        )
        opt = torch.optim.AdamW([{**g, "lr": pc.lr} for g in policy.get_optim_params()])
        gen = torch.Generator().manual_seed(1)
        steps, trained, accs = 0, 0.0, []
        with tqdm(desc=f"probe {backbone}", leave=False) as bar:
            for mark in marks:
                policy.train()
                while trained < mark:
                    t0 = time.perf_counter()
                    loss, _ = policy.forward(_probe_batch(pc, gen, pc.batch))
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    trained += time.perf_counter() - t0
                    steps += 1
                    bar.update(1)
                policy.eval()
                with torch.no_grad():
                    out = policy.predict_window(eval_batch)
                accs.append((out["refer_logits"].argmax(-1) == out["slot_label"]).float().mean().item())
        cells = " | ".join(f"{100 * a:.1f}%" for a in accs)
        lines.append(f"| {backbone} | {steps} | {steps * pc.batch / trained:.0f} | {cells} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = ArgumentParser(prog="refertrack-bench policy", description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default=BenchConfig.preset, choices=["tiny", "paper"])
    ap.add_argument("--steps", type=int, default=BenchConfig.steps)
    ap.add_argument("--batch", type=int, default=BenchConfig.batch)
    ap.add_argument("--histories", default=",".join(map(str, BenchConfig.histories)), help="comma-separated H values")
    ap.add_argument("--threads", type=int, default=BenchConfig.threads)
    ap.add_argument("--device", default=BenchConfig.device)
    ap.add_argument("--probe-encoders", type=float, default=0.0, metavar="SECONDS", help="instead: CNN vs tiny ViTs")
    a = ap.parse_args(argv)
    try:
        histories = tuple(int(x) for x in a.histories.split(","))
    except ValueError:
        ap.error(f"--histories must be comma-separated integers, got {a.histories!r}")
    if a.steps < 1 or a.batch < 1 or a.threads < 1 or min(histories) < 1 or a.probe_encoders < 0:
        ap.error(
            "expected --steps, --batch, --threads, --histories >= 1 and --probe-encoders >= 0, got "
            f"{a.steps}, {a.batch}, {a.threads}, {histories}, {a.probe_encoders}"
        )
    if a.probe_encoders > 0:
        print(probe_encoders(ProbeConfig(seconds=a.probe_encoders), a.threads))
        return
    bc = BenchConfig(
        preset=a.preset, steps=a.steps, batch=a.batch, histories=histories, threads=a.threads, device=a.device
    )
    print(table(run(bc), bc))


if __name__ == "__main__":
    main()
