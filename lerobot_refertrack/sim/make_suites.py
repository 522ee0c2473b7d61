"""Writes the fixed val suites ``sim/suites/val_{STT,DT,AT}.json``: ``python -m lerobot_refertrack.sim.make_suites``.

Each entry records the seed and what it must produce (instructions, distractor count), so that a changed generator is
caught by the tests instead of silently changing the benchmark. Bump ``episodes.SUITE_VERSION`` when it changes.
"""

from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser
from lerobot_refertrack.sim.episodes import SPLITS, SUITE_VERSION, sample_episode, suite_seed
from lerobot_refertrack.sim.scene import path_length


def suite_entries(split: str, n: int) -> list[dict]:
    out = []
    for i in tqdm(range(n), desc=f"suite {split}", leave=False):
        seed = suite_seed(split, i)
        ep = sample_episode(split, seed)
        out.append(
            {
                "index": i,
                "seed": seed,
                "num_distractors": len(ep.humans) - 1,
                "target_route_m": round(path_length(ep.humans[0].route), 3),
                "named_attributes": list(ep.named_attributes),
                "instruction": ep.instructions["train"],
                "instruction_heldout": ep.instructions["heldout"],
            }
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=100, help="episodes per split")
    ap.add_argument("--name", default="val", help="suite name")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "suites")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n must be >= 1, got {args.n}")
    for split in SPLITS:
        doc = {"version": SUITE_VERSION, "name": args.name, "split": split, "episodes": suite_entries(split, args.n)}
        path = args.out / f"{args.name}_{split}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {path} ({args.n} episodes)")


if __name__ == "__main__":
    main()
