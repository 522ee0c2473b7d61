"""``refertrack-demo``: one episode of a trained policy in ``evt_track``, shown as frames with boxes drawn.

Runs the policy exactly as ``lerobot-eval`` does (LeRobot's observation conversion, the saved processors,
``select_action``), draws the catalog and the referred slot on every camera frame, and writes an mp4 plus a PNG strip.

    refertrack-demo --policy-path outputs/demo/train/checkpoints/last/pretrained_model --task DT --out outputs/demo
"""

from __future__ import annotations

from pathlib import Path

import av
import cv2
import gymnasium as gym
import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation
from lerobot.policies.factory import make_pre_post_processors
from tqdm import tqdm

import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
from lerobot_refertrack.cli import ArgumentParser
from lerobot_refertrack.perception.draw import draw_catalog
from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy
from lerobot_refertrack.sim import GYM_NAMESPACE


def _batched(obs: dict) -> dict:
    """A single env's observation with a leading batch axis, as a vector env returns it."""
    return {k: _batched(v) if isinstance(v, dict) else np.asarray(v)[None] for k, v in obs.items()}


def run_episode(
    policy_path: str, task: str, seed: int, image_size: int, device: str = "cpu", max_steps: int | None = None
) -> tuple[list, dict]:
    """Returns the drawn frames and the episode's final info (empty if ``max_steps`` cut the episode)."""
    policy = RefertrackPolicy.from_pretrained(policy_path)
    policy.to(device).eval()
    pre, post = make_pre_post_processors(
        policy.config, pretrained_path=policy_path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    env = gym.make(f"{GYM_NAMESPACE}/{task}", image_size=image_size, num_slots=policy.config.num_slots, suite="val")
    obs, info = env.reset(seed=seed)
    instruction = env.unwrapped.task_description
    policy.reset()
    frames, final = [], {}
    for _ in tqdm(range(max_steps or env.unwrapped.cfg.metrics.max_steps), desc=f"{task} episode {seed}"):
        batch = preprocess_observation(_batched(obs))
        batch.update({k: torch.from_numpy(np.asarray(v)[None]) for k, v in obs.items() if k.startswith("catalog.")})
        batch = {(f"observation.{k}" if k.startswith("catalog.") else k): v for k, v in batch.items()}
        batch["task"] = [instruction]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch)))
        slot = int(policy.last_output["slot"][0])
        frames.append(
            draw_catalog(obs["pixels"]["front"], obs["catalog.boxes"], obs["catalog.valid"], slot, instruction)
        )
        obs, _, terminated, truncated, info = env.step(action[0].cpu().numpy())
        if terminated or truncated:
            final = info.get("final_info", info)
            break
    env.close()
    return frames, final


def write_outputs(frames: list[np.ndarray], out: Path, name: str, fps: int = 10, strip: int = 5) -> tuple[Path, Path]:
    """Writes ``<name>.mp4`` and a ``<name>.png`` strip of ``strip`` evenly spaced frames."""
    out.mkdir(parents=True, exist_ok=True)
    video = out / f"{name}.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for f in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        container.mux(stream.encode())
    idx = np.linspace(0, len(frames) - 1, num=min(strip, len(frames))).astype(int)
    picture = out / f"{name}.png"
    cv2.imwrite(str(picture), cv2.cvtColor(np.concatenate([frames[i] for i in idx], axis=1), cv2.COLOR_RGB2BGR))
    return video, picture


def main(argv: list[str] | None = None) -> None:
    parser = ArgumentParser(prog="refertrack-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--policy-path", required=True, help="a saved refertrack policy directory (or hub id)")
    parser.add_argument("--task", default="DT", choices=("STT", "DT", "AT"), help="split")
    parser.add_argument("--seed", type=int, default=0, help="episode seed of the val suite")
    parser.add_argument("--image-size", type=int, default=128, help="camera side in pixels")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--max-steps", type=int, default=None, help="cut the episode after this many steps")
    parser.add_argument("--out", default="outputs/demo", help="output folder")
    args = parser.parse_args(argv)
    for name, low in (("seed", 0), ("image_size", 64), ("max_steps", 1)):
        value = getattr(args, name)
        if value is not None and value < low:
            parser.error(f"--{name.replace('_', '-')} must be >= {low}, got {value}")
    frames, final = run_episode(args.policy_path, args.task, args.seed, args.image_size, args.device, args.max_steps)
    video, picture = write_outputs(frames, Path(args.out), f"episode_{args.task}_{args.seed}")
    keys = ("sr", "tr", "cr", "end_reason", "steps")
    print(f"{video}\n{picture}\n" + ", ".join(f"{k}={final.get(k)}" for k in keys if k in final))


if __name__ == "__main__":
    main()
