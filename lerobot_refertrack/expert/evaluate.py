"""SR / TR / CR of the oracle expert on the simulator's fixed val suites (the ceiling of the EVT-Bench table).

``python -m lerobot_refertrack.expert.evaluate --splits STT DT AT --image_size 128 --out outputs/expert_eval``
(``--set end_holonomic=false backup_holonomic=false`` changes ``OracleConfig`` fields, for an ablation)

Runs every episode of each ``val`` suite through the ``evt_track`` env (the sim's own end-of-episode metrics) and
aggregates with ``sim.metrics.aggregate``. Per-episode results and end reasons go to ``<out>/<split>.jsonl``; the table
to ``<out>/table.md``.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser
from lerobot_refertrack.expert.oracle import OracleConfig, OracleExpert, parse_overrides

STRAFE_MPS = 0.01  # a command with |vy| above this counts as a strafing step


def evaluate_split(
    split: str, image_size: int, limit: int | None, out: Path | None, config: OracleConfig | None = None
) -> tuple[object, list[dict]]:
    """Runs the oracle on the ``val`` suite of ``split``; returns (BenchResult, per-episode final infos)."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.sim import GYM_NAMESPACE
    from lerobot_refertrack.sim.episodes import load_suite
    from lerobot_refertrack.sim.metrics import aggregate

    n = len(load_suite(split, "val")["episodes"])
    n = min(n, limit) if limit else n
    env = gym.make(f"{GYM_NAMESPACE}/{split}", image_size=image_size, suite="val", render_mode=None)
    expert = OracleExpert(config)
    finals: list[dict] = []
    sink = open(out / f"{split}.jsonl", "w") if out else None  # noqa: SIM115
    try:
        with tqdm(total=n, desc=f"oracle {split}", unit="ep") as bar:
            for i in range(n):
                env.reset(seed=i)
                expert.reset()
                done, steps, strafing = False, 0, 0
                while not done:
                    command = expert.act(env.unwrapped.sim_state())
                    strafing += int(abs(float(command[1])) > STRAFE_MPS)
                    _, _, terminated, truncated, info = env.step(command)
                    done = bool(terminated or truncated)
                    steps += 1
                final = {k: info[k] for k in ("sr", "tr", "cr", "end_reason")}
                final.update(index=i, steps=steps, strafing_steps=strafing, final_distance=float(info["distance"]))
                finals.append(final)
                if sink:
                    sink.write(json.dumps(final) + "\n")
                    sink.flush()
                res = aggregate(finals)
                bar.update(1)
                bar.set_postfix(sr=f"{res.sr:.1f}", tr=f"{res.tr:.1f}", cr=f"{res.cr:.1f}")
    finally:
        env.close()
        if sink:
            sink.close()
    return aggregate(finals), finals


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--splits", nargs="+", default=["STT", "DT", "AT"], choices=("STT", "DT", "AT"))
    p.add_argument("--image_size", type=int, default=128, help="render size (the metrics scale their pixel bounds)")
    p.add_argument("--limit", type=int, default=None, help="at most this many episodes per suite")
    p.add_argument("--out", default="outputs/expert_eval")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="OracleConfig fields to change")
    args = p.parse_args(argv)
    if args.image_size < 64 or (args.limit is not None and args.limit < 1):
        p.error(f"expected --image_size >= 64 and --limit >= 1, got {args.image_size}, {args.limit}")
    try:
        config = parse_overrides(args.set)
    except ValueError as e:
        p.error(str(e))
    from lerobot_refertrack.sim.metrics import format_table

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, reasons, strafing = {}, {}, {}
    t0 = time.time()
    for split in args.splits:
        res, finals = evaluate_split(split, args.image_size, args.limit, out, config)
        results[split] = res
        reasons[split] = dict(Counter(f["end_reason"] for f in finals))
        share = sum(f["strafing_steps"] for f in finals) / max(sum(f["steps"] for f in finals), 1)
        strafing[split] = round(100 * share, 1)
    changed = f", {' '.join(args.set)}" if args.set else ""
    table = format_table(results, method=f"oracle expert ({args.image_size} px{changed})")
    text = (
        f"{table}\n\nend reasons: {json.dumps(reasons)}\n"
        f"steps with |vy| > {STRAFE_MPS} m/s, %: {json.dumps(strafing)}\nwall time: {time.time() - t0:.0f} s\n"
    )
    (out / "table.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
