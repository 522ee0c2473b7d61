"""``refertrack-bench copycat``: how much a checkpoint's command copies its own measured velocity.

A policy that reads the measured base velocity (``state_input``) can learn to repeat it, because the expert's next
command is close to its last one: offline that is the labels' best predictor, in closed loop it is a robot that
cannot brake. This bench rolls the checkpoint out on val episodes; at every step a twin runner sees the same frames
with one axis of the measured velocity shifted by ``offset``. The gain is the mean change of the twin's command on
that axis over the offset, on steps where both referred to a person: 1 = the command copies the input, 0 = it ignores
it. It also prints the correlation of the command with the measured velocity along the rollout::

    refertrack-bench copycat --policy-path checkpoints/refertrack_tiny_v3 --split STT --episodes 3,4
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser, checked


@dataclasses.dataclass
class CopycatConfig:
    policy_path: str  # a saved refertrack policy directory (or hub id)
    split: str = "STT"  # val suite
    episodes: tuple[int, ...] = (0, 1, 2)  # val episode seeds
    offset: float = -0.5  # shift of the twin's measured velocity, in the axis's unit (m/s or rad/s)
    axes: tuple[str, ...] = schema.STATE_NAMES  # measured-velocity components probed, one twin rollout each
    image_size: int = 128
    max_steps: int = 300  # episode cap
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.offset == 0 or not np.isfinite(self.offset):
            raise ValueError(f"offset must be a finite non-zero number, got {self.offset}")
        self.axes = schema.check_state_names(self.axes, "axes")
        if not self.episodes or self.max_steps < 1:
            raise ValueError(f"need at least one episode and max_steps >= 1, got {self.episodes}, {self.max_steps}")


def probe_axis(config: CopycatConfig, axis: int) -> dict:
    """Rolls out every episode once, with a twin shifted on ``axis``; returns gain, correlation and step counts."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.rollout import PolicyRunner, batched
    from lerobot_refertrack.sim import GYM_NAMESPACE

    runner, twin = PolicyRunner(config.policy_path, config.device), PolicyRunner(config.policy_path, config.device)
    env = gym.make(
        f"{GYM_NAMESPACE}/{config.split}",
        image_size=config.image_size,
        detector="sim",
        suite="val",
        render_mode=None,
        max_steps=config.max_steps,
        num_slots=runner.num_slots,
    )
    rows = []  # (measured, command, twin command, both referred) on the axis, per step
    try:
        for seed in tqdm(config.episodes, desc=f"copycat {schema.STATE_NAMES[axis]}", unit="ep"):
            obs, _ = env.reset(seed=seed)
            runner.reset()
            twin.reset()
            task = [str(env.unwrapped.task_description)]
            done = False
            while not done:
                action, slot = runner.act(batched(obs), task)
                shifted = dict(obs, agent_pos=np.asarray(obs["agent_pos"], np.float32).copy())
                shifted["agent_pos"][axis] += config.offset
                action2, slot2 = twin.act(batched(shifted), task)
                referred = slot[0] < runner.num_slots and slot2[0] < runner.num_slots
                rows.append((float(obs["agent_pos"][axis]), float(action[0, axis]), float(action2[0, axis]), referred))
                obs, _, terminated, truncated, _ = env.step(action[0])
                done = bool(terminated or truncated)
    finally:
        env.close()
    d = np.array(rows, dtype=np.float64)
    both = d[:, 3] > 0
    measured, command = d[both, 0], d[both, 1]
    corr = float(np.corrcoef(measured, command)[0, 1]) if both.sum() > 1 and measured.std() > 0 else float("nan")
    gain = float(np.mean(d[both, 2] - d[both, 1]) / config.offset) if both.any() else float("nan")
    return {"axis": schema.STATE_NAMES[axis], "gain": gain, "corr": corr, "steps": len(d), "referred": int(both.sum())}


def run(config: CopycatConfig) -> list[dict]:
    return [probe_axis(config, schema.STATE_NAMES.index(a)) for a in config.axes]


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="refertrack-bench copycat", description=__doc__.split("\n")[0])
    p.add_argument("--policy-path", required=True)
    p.add_argument("--split", default="STT", choices=["STT", "DT", "AT"])
    p.add_argument("--episodes", default="0,1,2", help="comma-separated val episode seeds")
    p.add_argument("--offset", type=float, default=-0.5)
    p.add_argument("--axes", default=",".join(schema.STATE_NAMES), help=f"a subset of {','.join(schema.STATE_NAMES)}")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    try:
        episodes = tuple(int(s) for s in a.episodes.split(","))
    except ValueError:
        p.error(f"--episodes must be comma-separated integers, got {a.episodes!r}")
    config = checked(
        p,
        lambda: CopycatConfig(
            a.policy_path, a.split, episodes, a.offset, tuple(a.axes.split(",")), a.image_size, a.max_steps, a.device
        ),
    )
    for row in run(config):
        print(json.dumps(row))


if __name__ == "__main__":
    main()
