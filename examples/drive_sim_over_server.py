"""The simulator as the robot, the policy behind ``refertrack-serve``: frames over loopback, commands executed.

Starts the server in this process on a free loopback port (or uses ``--url``), then for each val-suite episode: reset
the session with the episode's instruction, send every camera frame (JPEG, or PNG for a lossless check), and execute
the command of the reply, either the policy's own (``--controller policy``, the first waypoint over dt, what
``refertrack-eval`` executes) or pure pursuit on the waypoints (``--controller pure_pursuit``). Prints SR / TR / CR.

    python examples/drive_sim_over_server.py --policy-path outputs/train/.../pretrained_model --detector hog \\
        --split DT --n-episodes 5 --image-size 128

With ``--encoding png --controller policy`` the result is the same as
``refertrack-eval --pixel-detector <same detector>`` on the same seeds (tests/realworld/test_examples.py).
"""

from __future__ import annotations

import argparse
import json
from contextlib import nullcontext
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
from lerobot_refertrack.serve.client import RefertrackClient
from lerobot_refertrack.serve.pure_pursuit import PursuitConfig, pure_pursuit
from lerobot_refertrack.sim import GYM_NAMESPACE
from lerobot_refertrack.sim.metrics import aggregate, format_table


def drive(
    url: str,
    split: str,
    seeds: list[int],
    image_size: int,
    episode_length: int,
    encoding: str = "jpeg",
    controller: str = "policy",
    token: str = "",
) -> list[dict]:
    """Runs one episode per seed through the server; returns each episode's final info (sr, tr, cr, ...)."""
    env = gym.make(
        f"{GYM_NAMESPACE}/{split}", image_size=image_size, suite="val", render_mode=None, max_steps=episode_length
    )
    lim = env.unwrapped.limits  # the sim's base: pure pursuit commands within what it can execute
    vmax = lim.max_velocity
    pursuit = PursuitConfig(
        holonomic=True, max_vx=float(vmax[0]), min_vx=float(lim.min_vx), max_vy=float(vmax[1]), max_wz=float(vmax[2])
    )
    finals = []
    try:
        with RefertrackClient(url, token=token) as cli:
            for seed in tqdm(seeds, desc=f"{split} over the server", unit="ep"):
                obs, _ = env.reset(seed=seed)
                cli.reset(env.unwrapped.task_description)
                done, latency = False, []
                while not done:
                    reply = cli.step(obs["pixels"]["front"], encoding=encoding, velocity=obs["agent_pos"])
                    latency.append(reply["timing_ms"]["work"])
                    if controller == "policy":
                        cmd = np.array([reply["command"][k] for k in ("x.vel", "y.vel", "omega.vel")])
                    else:
                        cmd = pure_pursuit(np.array(reply["waypoints"]), pursuit)
                    obs, _, term, trunc, info = env.step(cmd)
                    done = bool(term or trunc)
                finals.append(
                    {k: info[k] for k in ("sr", "tr", "cr", "end_reason")}
                    | {"seed": seed, "steps": int(env.unwrapped.t), "median_server_ms": float(np.median(latency))}
                )
    finally:
        env.close()
    return finals


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", help="checkpoint to serve in this process (or give --url)")
    ap.add_argument("--url", default="", help="an already running refertrack-serve, e.g. ws://127.0.0.1:8765")
    ap.add_argument("--token", default="")
    ap.add_argument("--detector", default="checkpoint", help="the server's detector: checkpoint, hog, yolo:<w>")
    ap.add_argument("--split", default="DT", choices=("STT", "DT", "AT"))
    ap.add_argument("--n-episodes", type=int, default=5)
    ap.add_argument("--start-seed", type=int, default=0)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--episode-length", type=int, default=300)
    ap.add_argument("--encoding", default="jpeg", choices=("jpeg", "png"))
    ap.add_argument("--controller", default="policy", choices=("policy", "pure_pursuit"))
    ap.add_argument("--output", type=Path, help="write the per-episode results here (JSON)")
    a = ap.parse_args(argv)
    if not a.url and not a.policy_path:
        ap.error("give --policy-path (serve it here) or --url (an already running server)")
    if a.n_episodes < 1:
        ap.error(f"--n-episodes must be >= 1, got {a.n_episodes}")
    seeds = list(range(a.start_seed, a.start_seed + a.n_episodes))
    if a.url:
        ctx, url = nullcontext(), a.url
    else:
        from lerobot_refertrack.serve.runtime import Runtime
        from lerobot_refertrack.serve.server import ServeConfig, Server, ServerThread

        ctx = ServerThread(Server(Runtime(a.policy_path, a.detector), ServeConfig(port=0, token=a.token)))
    with ctx as st:
        url = a.url or st.url
        finals = drive(url, a.split, seeds, a.image_size, a.episode_length, a.encoding, a.controller, a.token)
    print(format_table({a.split: aggregate(finals)}, method=f"over the server ({a.encoding}, {a.controller})"))
    if a.output:
        a.output.parent.mkdir(parents=True, exist_ok=True)
        a.output.write_text(json.dumps(finals, indent=1))
    return finals


if __name__ == "__main__":
    main()
