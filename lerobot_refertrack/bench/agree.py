"""``refertrack-bench agree``: where a checkpoint's commands part from the oracle's, in closed loop, by oracle mode.

The checkpoint drives val episodes of one split. At every step the labelling oracle (``--oracle-set``, by default
the observable expert that labels the training data) is asked what it would do in the same state, told what was
executed (as in DAgger), and its mode recorded (``pursue``: the target in view with a free straight line; ``path``:
round walls, furniture or people; ``backup``; ``unstick``: the base held by something; ...). The table has one row
per (target in the catalog or not, mode): the share of those steps, the correlation of the policy's yaw rate with the
oracle's, and of the oracle's with the target box's horizontal offset, and the mean absolute yaw-rate and forward
speed gaps, and the share of steps whose command the free-space steering changed. Then, per episode outcome, the
share of *stalled* steps (a forward command > 0.2 m/s, measured |vx| < 0.05 m/s). The free-space scans the
checkpoint reads, its head's (``aux_free_space_loss_weight``) and the floor scan (``@steer_free_space=floor``), also
get their error against the simulator's label on these held-out frames, beside the floor of predicting each
column's mean. The yaw law is also fitted to the planner's own command (``plan 0``), before the evaluation switches
(steering, caps, stall recovery) change what is sent. A checkpoint with several plans (``planner_modes``) gets one
per plan, with the share of steps it was sent, and the law of the plan nearest the oracle's yaw rate at each step
(what a perfect score would pick). Run it as::

    refertrack-bench agree --policy-path checkpoints/refertrack_tiny_v5@fallback_stop=false --split STT --episodes 10

``path@switch=value`` takes ``refertrack-bench eval``'s evaluation switches.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.stall import StallRecoveryConfig

OBSERVABLE_SET = ("safety_s=0.1", "predict_s=0.1", "end_range=-1", "feedforward=0")  # the training labels' expert
STALL = StallRecoveryConfig()  # its stalled() defines a stalled step, as in the stall recovery
SCANS = {"the head": "free_space_m", "the floor scan": "floor_scan_m"}  # row name -> policy.last_output key
COLUMNS = (
    "episode",
    "shown",
    "box_dx",
    "mode",
    "policy_vx",
    "policy_wz",
    "oracle_vx",
    "oracle_wz",
    "measured_wz",
    "stalled",
    "steered",  # the free-space steering changed this step's command (steer_free_space)
)
PLAN_COLUMNS = ("plan_wz", "plan_sent")  # (K,) each plan's own command yaw rate (K = 1 for one plan), the one sent
YAW_LAW_MODE = "pursue"  # the oracle mode the yaw law is fitted on (the target in view, a free straight line)


@dataclasses.dataclass
class AgreeConfig:
    policy_path: str  # a saved refertrack policy directory, optionally with eval's @switch=value suffixes
    split: str = "STT"  # val suite
    episodes: int = 10  # the first N val episodes
    oracle_set: tuple[str, ...] = OBSERVABLE_SET  # OracleConfig overrides of the labelling expert
    image_size: int = 128
    max_steps: int = 300  # episode cap (the val suites' 300)
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.split not in ("STT", "DT", "AT") or self.episodes < 1 or self.max_steps < 1:
            raise ValueError(
                f"need split STT, DT or AT, episodes >= 1 and max_steps >= 1, got {self.split!r}, {self.episodes}, "
                f"{self.max_steps}"
            )


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1]) if len(a) > 2 and a.std() > 0 and b.std() > 0 else float("nan")


def summarize(steps: list[dict], outcomes: dict[int, bool], hfov_deg: float = 90.0) -> dict:
    """``steps``: one dict per step with ``COLUMNS``; ``outcomes``: episode -> success; ``hfov_deg`` the camera's.
    Returns ``{"modes": rows, "stalled": rows, "yaw_law": {"policy": fit, "oracle": fit}}``, the tables of the module
    docstring."""
    if not steps:
        raise ValueError("no steps to summarize")
    cols = {k: np.array([s[k] for s in steps]) for k in COLUMNS + (PLAN_COLUMNS if "plan_wz" in steps[0] else ())}
    rows = []
    for shown in (True, False):
        here = cols["shown"] == shown
        for mode in sorted(set(cols["mode"][here].tolist())):
            m = here & (cols["mode"] == mode)
            pw, ow = cols["policy_wz"][m], cols["oracle_wz"][m]
            rows.append(
                {
                    "target": "in the catalog" if shown else "not in the catalog",
                    "mode": mode,
                    "steps": int(m.sum()),
                    "share": float(m.sum() / max(here.sum(), 1)),
                    "corr_wz": _corr(pw, ow),
                    "corr_oracle_wz_box": _corr(ow, cols["box_dx"][m]) if shown else float("nan"),
                    "wz_gap": float(np.abs(pw - ow).mean()),
                    "vx_gap": float(np.abs(cols["policy_vx"][m] - cols["oracle_vx"][m]).mean()),
                    "steered": float(cols["steered"][m].mean()),
                }
            )
    stalled = []
    for success in (True, False):
        eps = [e for e, ok in outcomes.items() if ok == success]
        m = np.isin(cols["episode"], eps)
        stalled.append(
            {
                "episodes": "succeeded" if success else "failed",
                "n": len(eps),
                "stalled_share": float(cols["stalled"][m].mean()) if m.any() else float("nan"),
            }
        )
    return {"modes": rows, "stalled": stalled, "yaw_law": yaw_laws(cols, hfov_deg)}


def yaw_law(wz: np.ndarray, measured_wz: np.ndarray, bearing: np.ndarray) -> dict:
    """The least-squares fit wz = a * measured_wz + g * bearing + c over N steps ((N,) each): a, g, c and R^2."""
    x = np.stack([measured_wz, bearing, np.ones_like(bearing)], axis=1)  # (N, 3)
    if len(wz) < 4 or np.linalg.matrix_rank(x) < 3:
        return {"a": float("nan"), "g": float("nan"), "c": float("nan"), "r2": float("nan"), "steps": int(len(wz))}
    coef, *_ = np.linalg.lstsq(x, wz, rcond=None)
    total = float(((wz - wz.mean()) ** 2).sum())
    r2 = 1.0 - float(((wz - x @ coef) ** 2).sum()) / total if total > 0 else float("nan")
    return {"a": float(coef[0]), "g": float(coef[1]), "c": float(coef[2]), "r2": r2, "steps": int(len(wz))}


def yaw_laws(cols: dict[str, np.ndarray], hfov_deg: float) -> dict:
    """The policy's and the oracle's yaw laws on the steps with the target shown and the oracle in YAW_LAW_MODE;
    with ``plan_wz`` (N, K) also each plan's (with the share of those steps it was sent) and the oracle-nearest
    plan's."""
    m = cols["shown"].astype(bool) & (cols["mode"] == YAW_LAW_MODE)
    bearing = -cols["box_dx"][m] * np.radians(hfov_deg)  # (N,) rad, positive to the left like wz
    measured = cols["measured_wz"][m]
    laws = {who: yaw_law(cols[f"{who}_wz"][m], measured, bearing) for who in ("policy", "oracle")}
    if "plan_wz" in cols:
        plan_wz = cols["plan_wz"][m]  # (N, K)
        for j in range(plan_wz.shape[1]):
            laws[f"plan {j}"] = yaw_law(plan_wz[:, j], measured, bearing) | {
                "sent": float((cols["plan_sent"][m] == j).mean()) if m.any() else float("nan")
            }
        if plan_wz.shape[1] > 1:
            nearest = np.abs(plan_wz - cols["oracle_wz"][m][:, None]).argmin(1)  # (N,)
            laws["the plan nearest the oracle's"] = yaw_law(
                plan_wz[np.arange(len(nearest)), nearest], measured, bearing
            )
    return laws


def free_space_errors(pred_m: np.ndarray, label_m: np.ndarray) -> dict:
    """(N, F) predicted and simulated free space (metres) -> the head's mean absolute error, that of a constant
    per-column mean (the floor: a head that ignores the frame), and their correlation over all columns."""
    return {
        "mae_m": float(np.abs(pred_m - label_m).mean()),
        "mean_column_mae_m": float(np.abs(label_m - label_m.mean(0)).mean()),
        "corr": _corr(pred_m.ravel(), label_m.ravel()),
        "steps": int(len(label_m)),
    }


def _plan_columns(policy) -> dict:
    """The last step's ``PLAN_COLUMNS`` of env 0: the planner's own commands, before the evaluation switches
    (steering, caps, stall recovery) change the one sent. One plan: plan 0, always sent."""
    from lerobot_refertrack.policy.planner import first_command

    out, cfg = policy.last_output, policy.config
    several = "plans" in out
    plans = out["plans"][0] if several else out["waypoints"][:1]  # (K, M, 3); one plan: (1, M, 3)
    commands = first_command(plans, cfg.dt, cfg.waypoint_steps, cfg.command_horizon)  # (K, 3)
    return {"plan_wz": commands[:, 2].tolist(), "plan_sent": int(out["plan_sent"][0]) if several else 0}


def run(config: AgreeConfig) -> dict:
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.bench.eval import PolicyMethod, make_method
    from lerobot_refertrack.expert.oracle import OracleExpert, parse_overrides
    from lerobot_refertrack.rollout import batched
    from lerobot_refertrack.sim import GYM_NAMESPACE
    from lerobot_refertrack.sim.free_space import free_space

    oracle_config = parse_overrides(list(config.oracle_set))
    method = make_method(config.policy_path, config.device)  # eval's spelling: path[@gtbox][@switch=value...]
    if not isinstance(method, PolicyMethod):
        raise ValueError(f"agree compares a checkpoint with the oracle, got the baseline {config.policy_path!r}")
    runner = method.runner
    env = gym.make(
        f"{GYM_NAMESPACE}/{config.split}",
        image_size=config.image_size,
        detector="sim",
        suite="val",
        render_mode=None,
        num_slots=runner.num_slots,
        max_steps=config.max_steps,
        expose_target_box=runner.policy.config.needs_target_box,
        expose_free_space=runner.policy.config.needs_free_space,
    )
    detector = env.unwrapped.detector
    hfov_deg = float(env.unwrapped.cfg.hfov_deg)  # the camera's, for the box bearings of the yaw law
    free_cfg = env.unwrapped.free_space_config  # the camera's columns
    steps, outcomes = [], {}
    free_pred: dict[str, list[np.ndarray]] = {name: [] for name in SCANS}
    free_label: dict[str, list[np.ndarray]] = {name: [] for name in SCANS}
    try:
        for episode in tqdm(range(config.episodes), desc=f"agree {config.split}", unit="ep"):
            obs, _ = env.reset(seed=episode)
            runner.reset()
            oracle = OracleExpert(oracle_config)
            oracle.reset()
            task, last_vx, done, info = [str(env.unwrapped.task_description)], 0.0, False, {}
            while not done:
                state = env.unwrapped.sim_state()
                label = oracle.act(state)
                action, _ = runner.act(batched(obs), task)
                for name, key in SCANS.items():  # the scans of this frame (one env) the policy has
                    predicted = method.free_space_m(0, key)
                    if predicted is not None:
                        free_pred[name].append(predicted)
                        free_label[name].append(free_space(state, free_cfg))
                oracle.observe_executed(action[0])
                sources = list(detector.last_sources)  # the gt person behind each catalog row of this frame
                shown = state.target.id in sources
                box = detector.last_boxes[sources.index(state.target.id)] if shown else None
                measured = np.asarray(obs["agent_pos"], dtype=np.float64)
                steps.append(
                    _plan_columns(runner.policy)
                    | {
                        "episode": episode,
                        "shown": shown,
                        "box_dx": float((box[0] + box[2]) / 2 / config.image_size - 0.5) if shown else 0.0,
                        "mode": oracle.last_info["mode"],
                        "policy_vx": float(action[0, 0]),
                        "policy_wz": float(action[0, 2]),
                        "oracle_vx": float(label[0]),
                        "oracle_wz": float(label[2]),
                        "measured_wz": float(measured[2]),
                        "stalled": bool(STALL.stalled(last_vx, measured[0])),
                        "steered": method.steered(0),
                    }
                )
                last_vx = float(action[0, 0])
                obs, _, terminated, truncated, info = env.step(action[0])
                done = bool(terminated or truncated)
            outcomes[episode] = bool(float(info.get("sr", 0.0)) > 0)
    finally:
        env.close()
    out = summarize(steps, outcomes, hfov_deg)
    out["sr"] = 100.0 * float(np.mean(list(outcomes.values())))
    out["free_space"] = {
        name: free_space_errors(np.stack(pred), np.stack(free_label[name])) for name, pred in free_pred.items() if pred
    }
    return out


def format_tables(result: dict) -> str:
    lines = [
        "| target | oracle mode | share | steps | corr(policy wz, oracle wz) | corr(oracle wz, box offset) | "
        "mean abs wz gap | mean abs vx gap | steered |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["modes"]:
        lines.append(
            f"| {r['target']} | {r['mode']} | {r['share']:.2f} | {r['steps']} | {r['corr_wz']:.2f} | "
            f"{r['corr_oracle_wz_box']:.2f} | {r['wz_gap']:.2f} | {r['vx_gap']:.2f} | {r['steered']:.2f} |"
        )
    lines += ["", "| episodes | n | stalled steps |", "|---|---|---|"]
    lines += [f"| {r['episodes']} | {r['n']} | {r['stalled_share']:.2f} |" for r in result["stalled"]]
    laws = result.get("yaw_law", {})
    if laws:
        lines += [
            "",
            f"| yaw law ({YAW_LAW_MODE}, target shown) | g: per rad of bearing | a: per rad/s measured | c | R^2 "
            "| steps | share sent |",
            "|---|---|---|---|---|---|---|",
        ]
        for who, f in laws.items():
            sent = f"{f['sent']:.2f}" if "sent" in f else ""  # a plan's share of the steps it was sent
            lines.append(
                f"| {who} | {f['g']:.2f} | {f['a']:.2f} | {f['c']:.2f} | {f['r2']:.2f} | {f['steps']} | {sent} |"
            )
    if result.get("free_space"):
        lines += [
            "",
            "| free space per column | mean abs error (m) | a per-column constant's (m) | corr | steps |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {name} | {f['mae_m']:.2f} | {f['mean_column_mae_m']:.2f} | {f['corr']:.2f} | {f['steps']} |"
            for name, f in result["free_space"].items()
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="refertrack-bench agree", description=__doc__.split("\n")[0])
    p.add_argument("--policy-path", required=True, help="a saved policy directory, with eval's @switch=value")
    p.add_argument("--split", default="STT")
    p.add_argument("--episodes", type=int, default=10, help="the first N val episodes")
    p.add_argument("--oracle-set", nargs="*", default=list(OBSERVABLE_SET), metavar="FIELD=VALUE")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of Markdown")
    a = p.parse_args(argv)
    config = checked(
        p,
        lambda: AgreeConfig(
            a.policy_path, a.split, a.episodes, tuple(a.oracle_set), a.image_size, a.max_steps, a.device
        ),
    )
    result = checked(p, lambda: run(config))  # a bad path or switch: one line, exit 2
    print(
        json.dumps(result)
        if a.json
        else f"SR {result['sr']:.1f} over {config.episodes} episodes\n\n" + format_tables(result)
    )


if __name__ == "__main__":
    main()
