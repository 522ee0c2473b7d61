"""``refertrack-bench labels``: how well what the policy sees predicts the labelling expert's command.

Imitation can only fit the part of a label that its inputs determine. This bench runs the oracle (with
``--oracle-set`` changes, as ``refertrack-collect --oracle_set``) on training seeds, with the same executed-command
noise as the collection, and records at every step the label, the measured velocity, the target's catalog box over
the last ``history`` frames (the sim detector, as the data) and two privileged quantities: the distance to the target
and the target's speed away from the robot. A small MLP per input set is fitted on 4 of 5 episodes and scored on the
fifth (held-out R² of ``vx`` and ``wz``, over every step and over the pursuit steps)::

    refertrack-bench labels --episodes 40
    refertrack-bench labels --episodes 40 --oracle-set safety_s=0.1 predict_s=0.1 end_range=-1 feedforward=0

A label that the box history predicts poorly while the privileged pair predicts it well is one the policy can only
learn by copying its measured velocity.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.expert.oracle import OracleConfig, parse_overrides

AXES = {"vx": 0, "wz": 2}  # the label components scored
INPUTS = ("state", "box", "box+state", "privileged", "privileged+state")  # input sets (columns of roll_out joined by +)


@dataclasses.dataclass
class LabelsConfig:
    splits: tuple[str, ...] = ("STT", "DT")
    episodes: int = 40  # per split; every fifth is held out
    seed_start: int = 7000  # first training seed of the env
    oracle: OracleConfig = dataclasses.field(default_factory=OracleConfig)
    noise: tuple[float, float, float] = (0.2, 0.05, 0.4)  # std on the executed vx, vy, wz (refertrack-collect's)
    history: int = 3  # frames of the target's box
    image_size: int = 128
    num_slots: int = 8
    max_steps: int = 300
    fit_steps: int = 2500  # Adam steps of each MLP fit
    seed: int = 0

    def __post_init__(self) -> None:
        if self.episodes < 5 or self.history < 1 or self.fit_steps < 1 or self.max_steps < 1:
            raise ValueError(
                f"need episodes >= 5 (every fifth is held out), history, fit_steps and max_steps >= 1, got "
                f"{self.episodes}, {self.history}, {self.fit_steps}, {self.max_steps}"
            )
        if len(self.noise) != 3 or any(not v >= 0 for v in self.noise):
            raise ValueError(f"noise must be three std >= 0 for vx, vy, wz, got {self.noise}")


def box_history(boxes: list[np.ndarray], history: int) -> np.ndarray:
    """``(history * 5,)``: the last ``history`` target boxes (newest first, zeros before the episode) and whether
    each was in the catalog. boxes: the episode's (4,) normalized xyxy boxes so far, zeros when absent."""
    out = np.zeros((history, 5))
    for i, b in enumerate(reversed(boxes[-history:])):  # the last history boxes, newest first
        out[i, :4] = b
        out[i, 4] = float(b[3] > b[1])
    return out.reshape(-1)


class MLP:
    """A 2-layer ReLU MLP fitted by Adam on standardized inputs; ``predict`` maps (N, F) rows to (N, D) outputs."""

    def __init__(self, x: np.ndarray, y: np.ndarray, fit_steps: int, seed: int = 0, hidden: int = 128) -> None:
        """x: (N, F) inputs; y: (N,) or (N, D) targets; ``fit_steps`` Adam steps (lr 1e-3) on batches of 256."""
        import torch

        g = torch.Generator().manual_seed(seed)
        torch.manual_seed(seed)
        xt = torch.as_tensor(x, dtype=torch.float32)  # (N, F)
        yt = torch.as_tensor(y, dtype=torch.float32).reshape(len(xt), -1)  # (N, D)
        self.mu, self.sd = xt.mean(0), xt.std(0).clamp(min=1e-6)  # (F,) each
        self.net = torch.nn.Sequential(
            torch.nn.Linear(xt.shape[1], hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, yt.shape[1]),
        )
        opt = torch.optim.Adam(self.net.parameters(), 1e-3)
        xn = (xt - self.mu) / self.sd
        for _ in range(fit_steps):
            i = torch.randint(0, len(xn), (256,), generator=g)
            loss = ((self.net(xn[i]) - yt[i]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        self.net.eval()

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(N, F) -> (N, D) float64."""
        import torch

        with torch.no_grad():
            xt = (torch.as_tensor(x, dtype=torch.float32) - self.mu) / self.sd
            return self.net(xt).double().numpy()


def heldout_r2(x: np.ndarray, y: np.ndarray, test: np.ndarray, fit_steps: int, seed: int = 0) -> float:
    """Held-out R² of a 2x128 ReLU ``MLP`` fitted on the rows not in ``test`` (bool (N,)). x: (N, F); y: (N,)."""
    if test.all() or not test.any():
        raise ValueError(f"need rows on both sides of the split, got {int(test.sum())} held out of {len(test)}")
    net = MLP(x[~test], y[~test], fit_steps, seed)
    err = float(((net.predict(x[test])[:, 0] - y[test]) ** 2).mean())
    return float(1.0 - err / max(float(np.var(y[test], ddof=1)), 1e-12))


def roll_out(config: LabelsConfig) -> dict[str, np.ndarray]:
    """Oracle episodes with executed noise; per step the label, inputs, privileged pair, mode and episode."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.expert.oracle import OracleExpert
    from lerobot_refertrack.sim import GYM_NAMESPACE

    cols: dict[str, list] = {k: [] for k in ("label", "state", "box", "privileged", "pursue", "episode")}
    expert = OracleExpert(config.oracle)
    for s, split in enumerate(config.splits):
        env = gym.make(
            f"{GYM_NAMESPACE}/{split}",
            image_size=config.image_size,
            num_slots=config.num_slots,
            detector="sim",
            suite=None,
            render_mode=None,
            max_steps=config.max_steps,
            expose_target_box=True,
        )
        try:
            for i in tqdm(range(config.episodes), desc=f"labels {split}", unit="ep"):
                obs, _ = env.reset(seed=config.seed_start + i)
                expert.reset()
                rng = np.random.default_rng([config.seed, s, i])
                boxes: list[np.ndarray] = []
                done = False
                while not done:
                    state = env.unwrapped.sim_state()
                    label = expert.act(state)
                    to = np.asarray(state.target.position) - np.asarray(state.robot.position)  # (2,) robot -> target
                    d = float(np.hypot(*to))
                    away = float(np.asarray(state.target.velocity) @ to) / max(d, 1e-6)
                    boxes.append(np.asarray(obs["target.box"], dtype=np.float64))
                    cols["label"].append(label)
                    cols["state"].append(np.asarray(obs["agent_pos"], dtype=np.float64))
                    cols["box"].append(box_history(boxes, config.history))
                    cols["privileged"].append([d, away])
                    cols["pursue"].append(expert.last_info["mode"] == "pursue")
                    cols["episode"].append(i)
                    executed = label + rng.normal(0.0, 1.0, 3) * np.asarray(config.noise)
                    expert.observe_executed(executed)
                    obs, _, terminated, truncated, _ = env.step(executed.astype(np.float32))
                    done = bool(terminated or truncated)
        finally:
            env.close()
    return {k: np.asarray(v) for k, v in cols.items()}


def score(rows: dict[str, np.ndarray], config: LabelsConfig) -> dict:
    """Held-out R² per input set, label axis and step subset (``all``, ``pursue``; None where a subset has no step
    on one side of the split)."""
    test = rows["episode"] % 5 == 0
    out: dict = {"steps": int(len(test)), "pursue_share": round(float(rows["pursue"].mean()), 3)}
    for name in INPUTS:
        x = np.concatenate([rows[part] for part in name.split("+")], axis=1)  # (N, F): the named columns side by side
        for axis, j in AXES.items():
            for subset, m in (("all", np.ones(len(test), bool)), ("pursue", rows["pursue"].astype(bool))):
                if test[m].all() or not test[m].any():  # no such step on one side of the split
                    out[f"{name} {axis} {subset}"] = None
                    continue
                r2 = heldout_r2(x[m], rows["label"][m, j], test[m], config.fit_steps, config.seed)
                out[f"{name} {axis} {subset}"] = round(r2, 3)
    return out


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="refertrack-bench labels", description=__doc__.split("\n")[0])
    p.add_argument("--splits", default="STT,DT", help="comma-separated, of STT, DT, AT")
    p.add_argument("--episodes", type=int, default=40, help="per split; every fifth is held out")
    p.add_argument("--seed-start", type=int, default=7000)
    p.add_argument("--oracle-set", nargs="*", default=[], metavar="FIELD=VALUE", help="OracleConfig changes")
    p.add_argument("--history", type=int, default=3)
    p.add_argument("--fit-steps", type=int, default=2500)
    p.add_argument("--max-steps", type=int, default=300)
    a = p.parse_args(argv)
    from lerobot_refertrack.sim.episodes import SPLITS

    splits = tuple(s.strip() for s in a.splits.split(","))
    if any(s not in SPLITS for s in splits):
        p.error(f"--splits must be a comma-separated subset of STT,DT,AT, got {a.splits!r}")
    oracle = checked(p, lambda: parse_overrides(a.oracle_set))
    config = checked(
        p,
        lambda: LabelsConfig(
            splits=splits,
            episodes=a.episodes,
            seed_start=a.seed_start,
            oracle=oracle,
            history=a.history,
            fit_steps=a.fit_steps,
            max_steps=a.max_steps,
        ),
    )
    result = score(roll_out(config), config)
    print(json.dumps({"oracle_set": a.oracle_set, **result}, indent=1))


if __name__ == "__main__":
    main()
