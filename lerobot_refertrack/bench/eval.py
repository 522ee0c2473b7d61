"""``refertrack-bench eval``: the results table from one command, every method through the same episode loop.

Methods are checkpoints (a saved refertrack policy directory, optionally ``label=path``) and baselines by name
(``zero``, ``servo``, ``ibvs``, ``oracle``, ``ibvs_stall``, ``servo_stall``: ``lerobot_refertrack.baselines``). A
checkpoint spelled ``path@gtbox`` (``label=path@gtbox``) runs the paper's ablation "TVBI from ground-truth boxes":
the env exposes the target's catalog box and the policy feeds it back as TVBI instead of the row it referred to
(``RefertrackConfig.tvbi_boxes``). ``path@command_horizon=4``, ``path@fallback_stop=false``,
``path@fallback_turn_rate=1.0``, ``path@refer_centre_gain=1.0`` (IBVS's yaw law on the referred box),
``path@refer_track_bonus=2``, ``path@refer_gate_min_cos=0.7`` (the appearance gate of ``policy/appearance_gate.py``)
and ``path@stall_backout_steps=4`` (the stall recovery of ``stall.py``; the baselines ``ibvs_stall`` and
``servo_stall`` have it too) and
``path@steer_free_space=predicted`` (or ``ground_truth``, the env's true scan: the free-space steering of ``avoid.py``)
set those evaluation-only config fields of the loaded checkpoint (``EVAL_SWITCHES``);
suffixes combine (``path@gtbox@command_horizon=4``). ``path@refer_from=ground_truth`` is a diagnostic: the policy is
handed the right referral every step (the env exposes the target's row), so its row measures the waypoint head alone;
with ``@refer_fix=declined`` (or ``other_shown``, ``other_hidden``, "+"-joined) only those wrong referrals change.
Each method runs the packaged val suite of each split through ``sim.evaluate.run_callable`` (one vector env, the sim's
own end-of-episode metrics), with hooks that record, per step, who the method referred to (its catalog row matched
against the ground-truth boxes of the frame). One output folder receives:

- ``table.md``: SR / TR / CR per split and method, with the episode count and the standard error of SR, the
  failure breakdown per method (``failure_kind``: collision, never acquired, identity switch, lost), and each
  later method's SR minus the first one's, paired by episode (``paired_sr``);
- ``sr.png``: a bar chart of SR per split and method, with the standard error as error bars;
- ``episodes.jsonl``: one line per episode (method, split, seed, instruction, SR / TR / CR, end reason, steps,
  referral counts, longest run on a distractor, failure kind);
- ``videos/<method>/<split>_<seed>.{mp4,png}``: the first episodes of each split, the catalog drawn and the referred
  row highlighted.

    refertrack-bench eval --methods zero,servo,ibvs,oracle,tiny=outputs/train/tiny/checkpoints/last/pretrained_model \\
        --splits STT,DT,AT --n-episodes 100 --image-size 128 --detector sim --out outputs/bench_eval
    refertrack-bench eval --methods tiny=P,tiny_gtbox=P@gtbox --splits DT --out outputs/bench_gtbox   # the ablation
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.baselines import BASELINES, catalog_of, make_baseline, slot_identity
from lerobot_refertrack.bench.human_instructions import human_instruction
from lerobot_refertrack.sim.episodes import SPLITS
from lerobot_refertrack.sim.evaluate import run_callable
from lerobot_refertrack.sim.metrics import BenchResult, aggregate
from lerobot_refertrack.stall import StallRecoveryConfig

GTBOX_SUFFIX = "@gtbox"  # path@gtbox: the checkpoint with tvbi_boxes="ground_truth"


def _bool(value: str) -> bool:
    return {"true": True, "false": False}[value.lower()]  # KeyError: named by split_switches


# path@name=value: evaluation-only fields of RefertrackConfig a loaded checkpoint may have changed, and their parsers
EVAL_SWITCHES = {
    "command_horizon": int,
    "fallback_stop": _bool,
    "fallback_turn_rate": float,
    "fallback_max_speed": float,  # > 0: |vx|, |vy| clipped to this while nobody is referred (without the stop)
    "refer_centre_gain": float,  # > 0: IBVS's yaw law on the referred box, added to the command
    "refer_centre_mode": str,  # "replace": that law alone while a row is referred
    "refer_track_bonus": float,
    "refer_gate_min_cos": float,  # > 0: the appearance gate (policy/appearance_gate.py), with its template steps
    "refer_gate_template_steps": int,
    "refer_gate_keep_track": _bool,
    "refer_reid_weight": float,  # > 0: rows that look like the first referrals gain logits (re-identification)
    "refer_reid_center": float,
    "refer_motion_weight": float,  # > 0: rows where the referred box is predicted to be gain logits (motion_prior.py)
    "refer_motion_center": float,
    "refer_motion_sigma": float,
    "refer_motion_sigma_growth": float,
    "refer_motion_smoothing": float,
    "refer_motion_max_gap": int,
    "refer_none_bias": float,  # < 0: <NO_EXIST> loses this many logits, so a close second row is referred
    "refer_hold": str,  # "track" / "motion": a <NO_EXIST> answer kept on the last referred person's row
    "refer_hold_min_score": float,
    "refer_switch_delay_steps": int,  # > 0: no change of track for this many steps after the last one vanished
    "refer_from": str,  # "ground_truth": the policy's waypoints with the right referral (the env exposes the target)
    "refer_fix": str,  # with refer_from=ground_truth: the wrong referrals it corrects ("declined", "other_shown", ...)
    "refer_override_scope": str,  # "plan": the hold / correction steers the waypoints only, not the referral or queue
    "stall_backout_steps": int,  # > 0: back out of what holds the base (stall.py), with these two of its fields
    "stall_detect_steps": int,
    "stall_backout_speed": float,
    "steer_free_space": str,  # "predicted" / "ground_truth": free-space steering (avoid.py), with two of its fields
    "steer_horizon_s": float,
    "steer_clearance_m": float,
    "floor_box_margin": float,  # > 0: the floor scan leaves out people's boxes widened by this share of each side
    "steer_hold_turn": _bool,  # true: a turn in place keeps its side until a forward command (avoid.HeldSteering)
    "planner_send": int,  # with several plans (planner_modes): k always sends plan k, -1 the best-scored
}
STALL = StallRecoveryConfig()  # its definition of a stalled step (a forward command the base did not follow)
INSTRUCTION_SETS = ("train", "heldout", "human")  # the env's two phrasing sets, and bench/human_instructions.json
FAILURE_KINDS = ("collision", "never_acquired", "identity_switch", "lost_behind_walls", "lost_in_sight")


@dataclass
class EvalConfig:
    methods: list[str] = field(default_factory=lambda: ["zero", "ibvs", "oracle"])  # names or [label=]paths
    splits: list[str] = field(default_factory=lambda: list(SPLITS))
    n_episodes: int = 100  # per split (the val suites hold 100)
    start_seed: int = 0  # suite episode of the first seed
    image_size: int = 128  # camera side in pixels (the CPU setups use 128)
    num_slots: int = 8  # K catalog rows for the baselines (a checkpoint's own K wins for it)
    detector: str = "sim"  # "gt", "sim" (the noisy detector + ByteTrack of the data) or "module:attr"
    instructions: str = "train"  # one of INSTRUCTION_SETS
    episode_length: int = 300  # step cap (EVT-Bench: 300; shorter for smoke runs)
    batch_size: int = 2  # sub-envs of the vector env
    device: str = "cpu"  # torch device of the checkpoints
    switch_steps: int = 10  # identity switch: referring to a distractor for more than this many consecutive steps
    loss_onset_steps: int = 5  # a loss is "behind walls" when, this many steps into the last stretch without the
    # target in the catalog, walls or furniture lie on the straight line from the robot to it
    videos: int = 1  # episodes drawn per split and method (the first seeds)
    out: str = "outputs/bench_eval"

    def __post_init__(self) -> None:
        bad = [s for s in self.splits if s not in SPLITS]
        if bad or not self.splits:
            raise ValueError(f"unknown splits {bad or self.splits}; expected a non-empty subset of {SPLITS}")
        if self.instructions not in INSTRUCTION_SETS:
            raise ValueError(f"unknown instruction set {self.instructions!r}; expected one of {INSTRUCTION_SETS}")
        if not self.methods:
            raise ValueError("need at least one method (a baseline name or a checkpoint path)")
        for name, v in (
            ("n_episodes", self.n_episodes),
            ("batch_size", self.batch_size),
            ("num_slots", self.num_slots),
        ):
            if v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        if self.switch_steps < 1 or self.loss_onset_steps < 1 or self.videos < 0 or self.episode_length < 1:
            raise ValueError(
                f"need switch_steps >= 1, loss_onset_steps >= 1, videos >= 0, episode_length >= 1; got "
                f"{self.switch_steps}, {self.loss_onset_steps}, {self.videos}, {self.episode_length}"
            )


def parse_method(spec: str) -> tuple[str, str]:
    """``"ibvs"`` -> (ibvs, ibvs); ``"tiny=path"`` -> (tiny, path); ``"path"`` -> (the folder's name, path)."""
    label, _, target = spec.partition("=") if "=" in spec else ("", "", spec)
    target = target.strip()
    if target in BASELINES:
        return (label or target), target
    path = Path(target)
    if not (path / "config.json").is_file():
        raise ValueError(
            f"method {spec!r} is neither a baseline ({', '.join(sorted(BASELINES))}) nor a saved policy directory "
            f"(no {path / 'config.json'})"
        )
    name = label or (path.parent.parent.name if path.name == "pretrained_model" else path.name)
    return name, str(path)


def split_gtbox(spec: str) -> tuple[str, str]:
    """``"tiny=path@gtbox"`` -> (``"tiny=path"``, ``"ground_truth"``); any other spec -> (spec, ``"referred"``)."""
    spec = spec.strip()
    if spec.endswith(GTBOX_SUFFIX):
        return spec[: -len(GTBOX_SUFFIX)], "ground_truth"
    return spec, "referred"


def split_switches(spec: str) -> tuple[str, dict]:
    """``"tiny=path@command_horizon=4"`` -> (``"tiny=path"``, {command_horizon: 4}); ``@gtbox`` is left in place."""
    head, *parts = spec.strip().split("@")
    kept, switches = [], {}
    for part in parts:
        if "=" not in part:
            kept.append(part)
            continue
        key, _, value = part.partition("=")
        if key not in EVAL_SWITCHES:
            raise ValueError(f"method {spec!r}: unknown switch {key!r}; known: {', '.join(EVAL_SWITCHES)}, gtbox")
        try:
            switches[key] = EVAL_SWITCHES[key](value)
        except (KeyError, ValueError) as err:
            raise ValueError(f"method {spec!r}: bad value {value!r} for {key}") from err
    return "@".join([head, *kept]), switches


def parse_method_spec(spec: str) -> tuple[str, str, str, dict]:
    """(label, baseline name or checkpoint path, tvbi_boxes, evaluation switches). An unlabelled ``path@gtbox`` is
    named after the folder with ``_gtbox`` appended (``_command_horizon4`` and so on for switches), so it sits beside
    the plain checkpoint in one table."""
    base, switches = split_switches(spec)
    base, tvbi_boxes = split_gtbox(base)
    name, target = parse_method(base)
    if target in BASELINES and (tvbi_boxes == "ground_truth" or switches):
        raise ValueError(f"method {spec!r}: @ suffixes are for checkpoints, not the baseline {target!r}")
    if "=" not in base:
        name += "_gtbox" if tvbi_boxes == "ground_truth" else ""
        name += "".join(f"_{k}{str(v).lower()}" for k, v in switches.items())
    return name, target, tvbi_boxes, switches


def failure_kind(
    final: dict, ever_followed: bool, max_distractor_run: int, switch_steps: int, walls_at_loss: bool = False
) -> str | None:
    """Why an episode failed (None when it succeeded), in this order: the end reason was a collision; the robot never
    followed the target for one step (never acquired); it referred to a distractor for more than ``switch_steps``
    consecutive steps (identity switch); otherwise it lost the target (lost, or not following at the step cap):
    behind walls when ``walls_at_loss`` (walls hid it as its last stretch out of the catalog began), else in sight
    (out of the frame, too far, or hidden by a person, with a clear line to it)."""
    if float(final["sr"]) > 0:
        return None
    if final.get("end_reason") == "collision":
        return "collision"
    if not ever_followed:
        return "never_acquired"
    if max_distractor_run > switch_steps:
        return "identity_switch"
    return "lost_behind_walls" if walls_at_loss else "lost_in_sight"


def walls_hide_target(state) -> bool:
    """Whether walls or furniture lie on the straight line from the robot to the target in ``state`` (a SimState)."""
    from lerobot_refertrack.sim.scene import line_of_sight

    robot, target = np.asarray(state.robot.position), np.asarray(state.target.position)
    return not line_of_sight(robot, target, state.grid)


HIDDEN_CAUSES = ("out_of_view", "walls", "person", "unseen")  # why the target is out of the catalog (hidden_cause)


def hidden_cause(state, hfov_deg: float) -> str:
    """Why the target of ``state`` (a SimState) is out of the catalog, by geometry, the first reason that holds:
    ``out_of_view`` (its bearing lies outside the camera's ``hfov_deg``), ``walls`` (walls or furniture on the line
    to it), ``person`` (a nearer person's body covers its bearing), else ``unseen`` (in view with a clear line: the
    detector missed it or too few of its pixels showed)."""
    from lerobot_refertrack.sim.scene import wrap_angle

    robot = np.asarray(state.robot.position, dtype=float)

    def bearing_and_distance(p: np.ndarray) -> tuple[float, float]:
        d = np.asarray(p, dtype=float) - robot
        return wrap_angle(math.atan2(d[1], d[0]) - state.robot.yaw), float(np.hypot(*d))  # rad in [-pi, pi), metres

    target = state.target
    b_t, d_t = bearing_and_distance(target.position)
    if abs(b_t) > math.radians(hfov_deg) / 2:
        return "out_of_view"
    if walls_hide_target(state):
        return "walls"
    half_t = math.atan2(target.radius, max(d_t, 1e-6))  # rad, the target's angular half-width
    for h in state.humans:
        if h.is_target:
            continue
        b_h, d_h = bearing_and_distance(h.position)
        gap = abs(wrap_angle(b_h - b_t))
        if d_h < d_t and gap < half_t + math.atan2(h.radius, max(d_h, 1e-6)):
            return "person"
    return "unseen"


def sr_standard_error(result: BenchResult) -> float:
    """The standard error of SR in points: sqrt(p (1 - p) / n) * 100."""
    p = result.sr / 100.0
    return 100.0 * math.sqrt(max(p * (1.0 - p), 0.0) / result.episodes)


def paired_sr(rows: list[dict], method: str, control: str, split: str) -> tuple[float, float, int] | None:
    """SR of ``method`` minus ``control`` on the episodes (seeds) of ``split`` that both ran: (mean difference in
    points, its standard error sqrt(var(d) / n) with var's n - 1 divisor, n). None when fewer than 2 are shared.
    Both methods see the same episode per seed, so the pairing removes the spread between episodes."""

    def by_seed(name: str) -> dict:
        return {r["seed"]: r["sr"] for r in rows if r["method"] == name and r["split"] == split}

    a, b = by_seed(method), by_seed(control)
    seeds = sorted(set(a) & set(b))
    if len(seeds) < 2:
        return None
    d = 100.0 * (np.array([a[s] for s in seeds]) - np.array([b[s] for s in seeds]))  # (n,) points
    return float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d))), len(d)


@dataclass
class EpisodeLog:
    """What the hooks record of one episode of one sub-env."""

    seed: int
    instruction: str
    steps: int = 0
    referred_target: int = 0  # steps whose referred row is the target
    referred_distractor: int = 0  # steps whose referred row is another person
    distractor_target_shown: int = 0  # of those, steps where a catalog row was the target (a confusion, not a
    # substitution for a hidden target)
    referred_none: int = 0  # steps referring to <NO_EXIST>, a false positive or nothing
    none_target_shown: int = 0  # of those, steps where a catalog row was the target (a declined referral)
    distractor_run: int = 0  # the current run of distractor steps
    max_distractor_run: int = 0
    first_following_step: int | None = None  # 1-based step of the first following step
    hidden_run: int = 0  # steps in a row without the target in the catalog, up to now
    walls_at_loss: bool = False  # walls hid the target loss_onset_steps into the current hidden run
    hidden_cause: str | None = None  # HIDDEN_CAUSES at the first step of the current (or last) hidden run
    run_cause: str | None = None  # at the start of the current distractor run: the hidden cause or "target_shown"
    switch_cause: str | None = None  # run_cause of the first distractor run longer than switch_steps (a switch)
    steered: int = 0  # steps whose command the free-space steering changed (steer_free_space, avoid.py)
    stalled: int = 0  # steps after a forward command that the base did not follow (StallRecoveryConfig.stalled)
    last_vx: float = 0.0  # the forward command sent last step
    done: bool = False  # the episode ended: later transitions of its sub-env are frozen replays
    frames: list = field(default_factory=list)  # drawn frames, for the video episodes only

    def refer(self, who: str, target_shown: bool, switch_steps: int | None = None) -> None:
        """Counts one step's referral; with ``switch_steps``, the first identity switch's cause is kept (call
        ``sight`` first, so that ``hidden_cause`` is this step's)."""
        self.steps += 1
        if who == "target":
            self.referred_target += 1
        elif who == "distractor":
            self.referred_distractor += 1
            self.distractor_target_shown += int(target_shown)
        else:
            self.referred_none += 1
            self.none_target_shown += int(target_shown)
        self.distractor_run = self.distractor_run + 1 if who == "distractor" else 0
        self.max_distractor_run = max(self.max_distractor_run, self.distractor_run)
        if self.distractor_run == 1:
            self.run_cause = "target_shown" if target_shown else self.hidden_cause
        if switch_steps is not None and self.distractor_run == switch_steps + 1 and self.switch_cause is None:
            self.switch_cause = self.run_cause

    def sight(
        self,
        in_catalog: bool,
        walls_hide: Callable[[], bool],
        onset_steps: int,
        cause: Callable[[], str] | None = None,
    ) -> None:
        """Tracks the current stretch without the target in the catalog; ``cause()`` (``hidden_cause``) is asked at
        its first step, ``walls_hide()`` at its ``onset_steps``-th."""
        self.hidden_run = 0 if in_catalog else self.hidden_run + 1
        if self.hidden_run <= 1:
            self.walls_at_loss = False
        if self.hidden_run == 1 and cause is not None:
            self.hidden_cause = cause()
        if self.hidden_run == onset_steps:
            self.walls_at_loss = walls_hide()


class Recorder:
    """The hooks of ``run_callable`` for one method on one split: instructions, referral, following, videos, bar."""

    def __init__(self, method, split: str, config: EvalConfig, n_episodes: int, bar: tqdm) -> None:
        self.method, self.split, self.config, self.bar = method, split, config, bar
        self.video_seeds = set(range(config.start_seed, config.start_seed + config.videos))
        self.logs: dict[int, EpisodeLog] = {}
        self.active: list[EpisodeLog] = []
        self.successes = 0
        self.finished = 0
        self.n_episodes = n_episodes

    def instruction(self, env, seed: int) -> str:
        u = env.unwrapped
        if self.config.instructions != "human":
            return str(u.task_description)  # the env's phrasing set (train or heldout)
        named = tuple(getattr(u.episode, "named_attributes", ()))
        return human_instruction(dict(u.sim_state().target.attributes), named, seed)

    def on_reset(self, seeds: list[int], obs: dict, vec) -> None:
        self.active = []
        for i, seed in enumerate(seeds):
            log = EpisodeLog(seed=seed, instruction=self.instruction(vec.envs[i], seed))
            self.active.append(log)
            if seed < self.config.start_seed + self.n_episodes:
                self.logs[seed] = log
        self.method.reset(obs, vec, [log.instruction for log in self.active])

    def act(self, obs: dict, vec) -> np.ndarray:
        actions, slots = self.method.act(obs, vec, [log.instruction for log in self.active])
        for i, log in enumerate(self.active):
            if log.done:  # a frozen replay
                continue
            one = {k: v[i] for k, v in obs.items() if k != "pixels"}
            boxes, valid, _ = catalog_of(one)
            slot = slots[i]
            state = vec.envs[i].unwrapped.sim_state()
            in_catalog = any(slot_identity(boxes[k], state) == "target" for k in np.flatnonzero(valid > 0))
            referred = slot is not None and slot < len(valid) and valid[slot] > 0
            hfov = vec.envs[i].unwrapped.cfg.hfov_deg
            cause = partial(hidden_cause, state, hfov)
            log.sight(in_catalog, partial(walls_hide_target, state), self.config.loss_onset_steps, cause)
            who = slot_identity(boxes[slot], state) if referred else "none"
            log.refer(who, in_catalog, self.config.switch_steps)
            log.steered += int(isinstance(self.method, PolicyMethod) and self.method.steered(i))
            log.stalled += int(STALL.stalled(log.last_vx, float(np.asarray(obs["agent_pos"][i])[0])))
            log.last_vx = float(actions[i][0])
            if log.seed in self.video_seeds:
                from lerobot_refertrack.perception.draw import draw_catalog, draw_free_space

                frame = obs["pixels"]["front"][i]
                img = draw_catalog(frame, boxes, valid, None if slot is None else int(slot), log.instruction)
                free = self.method.free_space_m(i) if isinstance(self.method, PolicyMethod) else None
                if free is not None:  # the free-space head's view of this frame, as bars
                    draw_free_space(img, free, self.method.runner.policy.config.free_space_range_m)
                log.frames.append(img)
        return actions

    def on_step(self, info: dict, before: np.ndarray, now: np.ndarray) -> None:
        following = np.asarray(info.get("following", np.zeros(len(now), bool)))
        final = info.get("final_info", {})  # SAME_STEP autoreset: the last step's info of the sub-envs that ended
        for i, log in enumerate(self.active):
            if before[i]:
                continue
            if bool(following[i]) and log.first_following_step is None:
                log.first_following_step = log.steps
            if now[i]:
                if log.seed in self.video_seeds and log.frames:
                    self.write_video(log)
                log.done, log.frames = True, []
                if log.seed in self.logs:
                    sr = final.get("sr")
                    self.successes += int(sr is not None and float(np.asarray(sr)[i]) > 0)
                    self.finished += 1
                    self.bar.update(1)
                    self.bar.set_postfix(sr=f"{100.0 * self.successes / self.finished:.1f}")

    def write_video(self, log: EpisodeLog) -> None:
        from lerobot_refertrack.demo import write_outputs

        folder = Path(self.config.out) / "videos" / self.method.name
        write_outputs(log.frames, folder, f"{self.split}_{log.seed}")


class BaselineMethod:
    """One baseline controller per sub-env (a SyncVectorEnv: the controllers read ``vec.envs[i]``). ``baseline``: a
    name of ``BASELINES``, or a function returning a fresh controller (``reset(obs, env)``, ``act(obs, env)``)."""

    def __init__(self, name: str, baseline: str | Callable[[], object]) -> None:
        self.name = name
        self.make = (lambda: make_baseline(baseline)) if isinstance(baseline, str) else baseline
        self.controllers: list = []

    @staticmethod
    def _one(obs: dict, i: int) -> dict:
        return {k: (v[i] if not isinstance(v, dict) else {c: x[i] for c, x in v.items()}) for k, v in obs.items()}

    def reset(self, obs: dict, vec, tasks: list[str]) -> None:
        self.controllers = [self.make() for _ in range(vec.num_envs)]
        for i, c in enumerate(self.controllers):
            c.reset(self._one(obs, i), vec.envs[i])

    def act(self, obs: dict, vec, tasks: list[str]) -> tuple[np.ndarray, list[int | None]]:
        out = [c.act(self._one(obs, i), vec.envs[i]) for i, c in enumerate(self.controllers)]
        return np.stack([a for a, _ in out]).astype(np.float32), [s for _, s in out]


class PolicyMethod:
    """A saved refertrack policy, batched over the sub-envs (``rollout.PolicyRunner``)."""

    def __init__(
        self, name: str, path: str, device: str, tvbi_boxes: str = "referred", switches: dict | None = None
    ) -> None:
        from lerobot_refertrack.rollout import PolicyRunner

        self.name, self.path, self.tvbi_boxes = name, path, tvbi_boxes
        self.runner = PolicyRunner(path, device, tvbi_boxes, switches)

    def reset(self, obs: dict, vec, tasks: list[str]) -> None:
        self.runner.reset()

    def act(self, obs: dict, vec, tasks: list[str]) -> tuple[np.ndarray, list[int | None]]:
        actions, slots = self.runner.act(obs, tasks)
        return actions, [int(s) for s in slots]

    def free_space_m(self, env_index: int, key: str = "free_space_m") -> np.ndarray | None:
        """(F,) metres of free space the policy saw in sub-env ``env_index``'s last frame: the head's prediction
        (``free_space_m``) or the floor scan (``floor_scan_m``, steer_free_space 'floor'); None without it."""
        free = self.runner.policy.last_output.get(key)
        return None if free is None else free[env_index].float().cpu().numpy()

    def steered(self, env_index: int) -> bool:
        """Whether the free-space steering changed sub-env ``env_index``'s last command (False without it)."""
        steered = self.runner.policy.last_output.get("steered")
        return bool(steered is not None and steered[env_index])


def make_method(spec: str, device: str):
    name, target, tvbi_boxes, switches = parse_method_spec(spec)
    if target in BASELINES:
        return BaselineMethod(name, target)
    return PolicyMethod(name, target, device, tvbi_boxes, switches)


def evaluate_method(method, split: str, config: EvalConfig) -> list[dict]:
    """Every episode of ``split`` for ``method``: final infos joined with the recorded per-step facts."""
    from lerobot_refertrack.sim.config import EvtTrackEnvConfig

    num_slots = method.runner.num_slots if isinstance(method, PolicyMethod) else config.num_slots
    env_cfg = EvtTrackEnvConfig(
        task=split,
        image_size=config.image_size,
        num_slots=num_slots,
        detector=config.detector,
        phrasing="heldout" if config.instructions == "heldout" else "train",
        episode_length=config.episode_length,
        render_mode=None,
        expose_target_box=isinstance(method, PolicyMethod) and method.runner.policy.config.needs_target_box,
        expose_free_space=isinstance(method, PolicyMethod) and method.runner.policy.config.needs_free_space,
    )
    vec = env_cfg.create_envs(config.batch_size)[env_cfg.type][0]
    bar = tqdm(total=config.n_episodes, desc=f"{method.name} {split}", unit="ep")
    rec = Recorder(method, split, config, config.n_episodes, bar)
    try:
        finals = run_callable(vec, rec.act, config.n_episodes, config.start_seed, rec.on_reset, rec.on_step)
    finally:
        bar.close()
        vec.close()
    rows = []
    for f in finals:
        log = rec.logs[f["seed"]]
        row = {
            "method": method.name,
            "split": split,
            "seed": f["seed"],
            "instruction": log.instruction,
            "sr": float(f["sr"]),
            "tr": float(f["tr"]),
            "cr": float(f["cr"]),
            "end_reason": f.get("end_reason"),
            "steps": int(f["steps"]),
            "referred_target": log.referred_target,
            "referred_distractor": log.referred_distractor,
            "distractor_target_shown": log.distractor_target_shown,
            "referred_none": log.referred_none,
            "none_target_shown": log.none_target_shown,
            "max_distractor_run": log.max_distractor_run,
            "first_following_step": log.first_following_step,
            "walls_at_loss": log.walls_at_loss,
            "hidden_cause": log.hidden_cause,
            "switch_cause": log.switch_cause,
            "steered": log.steered,
            "stalled": log.stalled,
            "action_clipped": int(f["action_clipped"]),
        }
        row["failure"] = failure_kind(
            f, log.first_following_step is not None, log.max_distractor_run, config.switch_steps, log.walls_at_loss
        )
        rows.append(row)
    return rows


def results_table(rows: list[dict], config: EvalConfig) -> str:
    """The Markdown of ``table.md``: SR (± s.e.) / TR / CR per split, then the failure breakdown."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    splits = [s for s in SPLITS if any(r["split"] == s for r in rows)]
    lines = [
        f"Val suites, {config.image_size} px, detector `{config.detector}`, instructions `{config.instructions}`, "
        f"step cap {config.episode_length}. SR ± its standard error / TR / CR in %; n = episodes per cell.",
        "",
        "| Method | " + " | ".join(f"{s} (SR ± s.e. / TR / CR)" for s in splits) + " |",
        "|---|" + "---|" * len(splits),
    ]
    for m in methods:
        cells = []
        for s in splits:
            sel = [r for r in rows if r["method"] == m and r["split"] == s]
            if not sel:
                cells.append("-")
                continue
            res = aggregate(sel)
            cells.append(
                f"{res.sr:.1f} ± {sr_standard_error(res):.1f} / {res.tr:.1f} / {res.cr:.1f} (n={res.episodes})"
            )
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Failures per method and split (episodes; identity switch = referring to a distractor for more than "
        f"{config.switch_steps} consecutive steps; distractor steps = the share of all steps that referred to a "
        f"distractor, in %):",
        "",
        "| Method | Split | failed | "
        + " | ".join(k.replace("_", " ") for k in FAILURE_KINDS)
        + " | distractor steps |",
        "|---|---|---|" + "---|" * (len(FAILURE_KINDS) + 1),
    ]
    for m in methods:
        for s in splits:
            sel = [r for r in rows if r["method"] == m and r["split"] == s]
            if sel:
                counts = [sum(r["failure"] == k for r in sel) for k in FAILURE_KINDS]
                failed = sum(r["failure"] is not None for r in sel)
                steps = sum(r.get("steps", 0) for r in sel)
                share = f"{100.0 * sum(r.get('referred_distractor', 0) for r in sel) / steps:.1f}" if steps else "-"
                lines.append(f"| {m} | {s} | {failed} | " + " | ".join(str(c) for c in counts) + f" | {share} |")
    causes = ("target_shown", *HIDDEN_CAUSES)
    lines += [
        "",
        "Identity-switch episodes by where the target was as the switching run began (target shown: in the catalog; "
        "else why it was out of it, by geometry: out of view, walls, a nearer person over it, unseen = a detector "
        "miss):",
        "",
        "| Method | Split | " + " | ".join(c.replace("_", " ") for c in causes) + " |",
        "|---|---|" + "---|" * len(causes),
    ]
    for m in methods:
        for s in splits:
            sel = [r for r in rows if r["method"] == m and r["split"] == s and r["failure"] == "identity_switch"]
            if sel:
                counts = [sum(r.get("switch_cause") == c for r in sel) for c in causes]
                lines.append(f"| {m} | {s} | " + " | ".join(str(c) for c in counts) + " |")
    paired = [(m, s, paired_sr(rows, m, methods[0], s)) for m in methods[1:] for s in splits]
    paired = [(m, s, p) for m, s, p in paired if p is not None]
    if paired:
        lines += [
            "",
            f"SR minus `{methods[0]}`'s on the same episodes (paired by seed; ± the standard error of the mean "
            "difference):",
            "",
            "| Method | Split | paired SR difference | n |",
            "|---|---|---|---|",
        ]
        lines += [f"| {m} | {s} | {p[0]:+.1f} ± {p[1]:.1f} | {p[2]} |" for m, s, p in paired]
    return "\n".join(lines) + "\n"


def bar_chart(rows: list[dict], path: Path) -> None:
    """``sr.png``: SR per split, one bar per method, standard-error whiskers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in rows))
    splits = [s for s in SPLITS if any(r["split"] == s for r in rows)]
    width = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(1.5 + 1.2 * len(splits) * max(len(methods), 1) * 0.5, 3.2))
    for j, m in enumerate(methods):
        srs, ses = [], []
        for s in splits:
            sel = [r for r in rows if r["method"] == m and r["split"] == s]
            res = aggregate(sel) if sel else None
            srs.append(res.sr if res else 0.0)
            ses.append(sr_standard_error(res) if res else 0.0)
        x = np.arange(len(splits)) + (j - (len(methods) - 1) / 2) * width
        ax.bar(x, srs, width, yerr=ses, capsize=3, label=m)
    ax.set_xticks(np.arange(len(splits)), splits)
    ax.set_ylabel("SR (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=min(len(methods), 4), loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(config: EvalConfig, methods: list | None = None) -> list[dict]:
    """Evaluates every method on every split and writes the output folder. Returns the per-episode rows.
    ``methods``: built ones (``BaselineMethod``, ``PolicyMethod``) instead of ``config.methods``' specs."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    if methods is None:  # a bad method fails before any episode
        methods = [make_method(spec, config.device) for spec in config.methods]
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method labels must differ, got {names}; name them with label=path")
    rows: list[dict] = []
    t0 = time.time()
    with open(out / "episodes.jsonl", "w") as sink:
        for method in methods:
            for split in config.splits:
                for row in evaluate_method(method, split, config):
                    rows.append(row)
                    sink.write(json.dumps(row) + "\n")
                sink.flush()
    table = results_table(rows, config)
    (out / "table.md").write_text(table)
    (out / "config.json").write_text(json.dumps({**asdict(config), "wall_s": round(time.time() - t0, 1)}, indent=1))
    bar_chart(rows, out / "sr.png")
    print(table)
    return rows


def parse_args(argv: list[str] | None) -> EvalConfig:
    d = EvalConfig()
    p = argparse.ArgumentParser(prog="refertrack-bench eval", description=__doc__.split("\n")[0])
    p.add_argument(
        "--methods",
        default=",".join(d.methods),
        help="comma-separated baselines and [label=]checkpoints; checkpoint@gtbox = TVBI from ground-truth boxes",
    )
    p.add_argument("--splits", default=",".join(d.splits), help="comma-separated subset of STT,DT,AT")
    p.add_argument("--n-episodes", type=int, default=d.n_episodes)
    p.add_argument("--start-seed", type=int, default=d.start_seed)
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--num-slots", type=int, default=d.num_slots, help="K for the baselines")
    p.add_argument("--detector", default=d.detector, help="'gt', 'sim' or 'module:attr'")
    p.add_argument("--instructions", default=d.instructions, choices=INSTRUCTION_SETS)
    p.add_argument("--episode-length", type=int, default=d.episode_length)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--device", default=d.device)
    p.add_argument("--switch-steps", type=int, default=d.switch_steps)
    p.add_argument("--videos", type=int, default=d.videos, help="episodes drawn per split and method")
    p.add_argument("--out", default=d.out)
    a = p.parse_args(argv)
    try:
        config = EvalConfig(
            methods=[m.strip() for m in a.methods.split(",") if m.strip()],
            splits=[s.strip() for s in a.splits.split(",") if s.strip()],
            n_episodes=a.n_episodes,
            start_seed=a.start_seed,
            image_size=a.image_size,
            num_slots=a.num_slots,
            detector=a.detector,
            instructions=a.instructions,
            episode_length=a.episode_length,
            batch_size=a.batch_size,
            device=a.device,
            switch_steps=a.switch_steps,
            videos=a.videos,
            out=a.out,
        )
    except ValueError as err:
        p.error(str(err))
    for spec in a.methods.split(","):  # a method that is neither a baseline nor a checkpoint: one line, exit 2
        if spec.strip():
            try:
                parse_method_spec(spec)
            except ValueError as err:
                p.error(str(err))
    return config


def main(argv: list[str] | None = None) -> None:
    config = parse_args(argv)
    try:
        run(config)
    except ValueError as err:
        raise SystemExit(f"refertrack-bench eval: {err}") from err


if __name__ == "__main__":
    main()
