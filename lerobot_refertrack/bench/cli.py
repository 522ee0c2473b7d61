"""``refertrack-bench {policy,sim,data,refer,copycat,labels,boxbc,agree,eval,serve,detector,size,cache,gpu} [args...]``:
``bench.<name>.main``."""

from __future__ import annotations

import argparse
import importlib
import sys

from lerobot_refertrack.cli import ArgumentParser

BENCHES = {
    "policy": "per-step latency of streaming inference, with KV reuse off and history recompute on",
    "sim": "evt_track env steps per second, at 128 and 384, one env and a vector env of 2",
    "data": "collection samples/s with 1 and 2 workers, and training-loader samples/s",
    "refer": "a checkpoint's refer accuracy on a dataset, with and without the TVBI history, by catalog case",
    "copycat": "how much a checkpoint's command copies its measured-velocity input, in closed loop",
    "labels": "how well the box history, the measured velocity and privileged state predict the expert's labels",
    "boxbc": "a dataset's labels in closed loop: an MLP on the referred box history + velocity, perfect referral",
    "agree": "where a checkpoint's commands part from the oracle's in closed loop, by oracle mode; stalls",
    "eval": "the results table: checkpoints and baselines on the val suites, failures, chart, episodes, videos",
    "serve": "refertrack-serve under load and faults on loopback: latency, stale drops, errors, memory",
    "detector": "a pixel detector's recall and precision on held-out evt_track renders",
    "size": "memory and FLOPs of a training step at real size, computed from the configs (nothing run)",
    "cache": "training samples/s with and without the frozen-feature cache, paper-class dimensions, tiny ViTs",
    "gpu": "the paper preset, random weights, bf16: streaming latency, training step, peak memory (any device)",
}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    lines = "\n".join(f"  {k:<8}{v}" for k, v in BENCHES.items())
    p = ArgumentParser(
        prog="refertrack-bench",
        description=f"benchmarks; 'refertrack-bench NAME --help' for the options of one:\n{lines}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("bench", choices=sorted(BENCHES), help="which benchmark")
    a = p.parse_args(argv[:1])
    module = importlib.import_module(f"lerobot_refertrack.bench.{a.bench}")
    module.main(argv[1:])


if __name__ == "__main__":
    main()
