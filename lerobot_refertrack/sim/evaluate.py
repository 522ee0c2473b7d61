"""``refertrack-eval``: SR / TR / CR per split in the EVT-Bench table format, on the packaged val suites.

A LeRobot policy (``--policy.path``-style directory or hub id) runs through LeRobot's own ``eval_policy`` (the same
rollout as ``lerobot-eval``, batched over a vector env); each sub-env records its episodes' final infos
(``sim/wrappers.py``), which are aggregated here. Any other controller can be scored with ``run_callable``.

    refertrack-eval --policy-path outputs/train/refertrack_tiny/checkpoints/last/pretrained_model \\
        --splits STT,DT,AT --image-size 128 --n-episodes 100 --batch-size 2 --device cpu
    refertrack-eval --baseline servo --splits STT,DT,AT --image-size 128   # lerobot_refertrack/baselines, by name
    refertrack-eval --policy-path P --splits DT --image-size 128 --tvbi-boxes ground_truth  # the paper's ablation

``--tvbi-boxes ground_truth`` evaluates a trained checkpoint, without retraining, in the paper's ablation "TVBI from
ground-truth boxes": the env exposes the target's catalog box (``--env.expose_target_box``) and the policy pushes it
into its FIFO of TVBI boxes instead of the row it referred to (``RefertrackConfig.tvbi_boxes``); it still refers and
acts as usual.

The catalog comes from the noisy detector with ByteTrack ids (``--detector sim``, the one expert data is collected
with) unless ``--detector gt`` is given; tables from the ground-truth detector say so in their row label.

torch and lerobot's eval are imported only when a policy is evaluated: the rest of this room stays torch-free.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.sim.episodes import SPLITS
from lerobot_refertrack.sim.metrics import BenchResult, aggregate, format_table

NEW_ROLLOUT_OPTION = "lerobot_new_rollout"  # lerobot.envs.utils.NEW_ROLLOUT_OPTION (kept here to stay torch-free)
ActFn = Callable[[dict, "object"], np.ndarray]  # (batched obs, vector env) -> (B, 3) actions
ResetHook = Callable[[list[int], dict, "object"], None]  # (reset seeds, batched obs, vector env)
StepHook = Callable[[dict, np.ndarray, np.ndarray], None]  # (vector info, done before the step, done after it)


def collect_finals(vec, start_seed: int, n_episodes: int) -> list[dict]:
    """The recorded final infos of the episodes seeded ``start_seed .. start_seed + n_episodes - 1``, by seed."""
    finals = [f for per_env in vec.call("pop_final_infos") for f in per_env]
    wanted = {s: None for s in range(start_seed, start_seed + n_episodes)}
    for f in finals:
        if f["seed"] in wanted and wanted[f["seed"]] is None:
            wanted[f["seed"]] = f
    missing = [s for s, f in wanted.items() if f is None]
    if missing:
        raise RuntimeError(f"no final info for episode seeds {missing[:5]} (of {len(missing)}); did they run?")
    return [wanted[s] for s in sorted(wanted)]


def run_callable(
    vec,
    act: ActFn,
    n_episodes: int,
    start_seed: int = 0,
    on_reset: ResetHook | None = None,
    on_step: StepHook | None = None,
) -> list[dict]:
    """Runs ``n_episodes`` in batches over the vector env with a numpy controller; returns their final infos.

    ``on_reset(seeds, obs, vec)`` runs after each batch's reset and ``on_step(info, done_before, done_now)`` after each
    vector step (``done_before``: the sub-envs already finished before it, whose transitions are replays), so an
    evaluator can record per-step facts without a loop of its own. A batch past ``n_episodes`` still runs its
    ``num_envs`` seeds; only the first ``n_episodes`` are returned.
    """
    n_envs = vec.num_envs
    for b in tqdm(range(0, n_episodes, n_envs), desc="episodes", leave=False):
        seeds = [start_seed + b + i for i in range(n_envs)]
        obs, _ = vec.reset(seed=seeds, options={NEW_ROLLOUT_OPTION: True})
        if on_reset is not None:
            on_reset(seeds, obs, vec)
        done = np.zeros(n_envs, dtype=bool)
        while not done.all():
            obs, _, term, trunc, info = vec.step(act(obs, vec))
            before = done.copy()
            done |= term | trunc
            if on_step is not None:
                on_step(info, before, done.copy())
    return collect_finals(vec, start_seed, n_episodes)


def run_baseline(
    name: str,
    split: str,
    n_episodes: int = 100,
    image_size: int = 128,
    detector: str = "sim",
    start_seed: int = 0,
    episode_length: int = 300,
    progress: bool = True,
) -> tuple[BenchResult, list[dict]]:
    """Runs the baseline ``name`` of ``lerobot_refertrack.baselines`` (zero, servo, ibvs, oracle) on episodes
    ``start_seed ..`` of the val suite of ``split``, one env; returns the aggregate and the per-episode final infos."""
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)
    from lerobot_refertrack.baselines import make_baseline
    from lerobot_refertrack.sim import GYM_NAMESPACE

    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    ctrl = make_baseline(name)
    env = gym.make(
        f"{GYM_NAMESPACE}/{split}",
        image_size=image_size,
        detector=detector,
        suite="val",
        render_mode=None,
        max_steps=episode_length,
    )
    finals: list[dict] = []
    try:
        bar = tqdm(range(start_seed, start_seed + n_episodes), desc=f"{name} {split}", unit="ep", disable=not progress)
        for seed in bar:
            obs, _ = env.reset(seed=seed)
            ctrl.reset(obs, env)
            done = False
            while not done:
                action, _ = ctrl.act(obs, env)
                obs, _, terminated, truncated, info = env.step(action)
                done = bool(terminated or truncated)
            finals.append(
                {k: info[k] for k in ("sr", "tr", "cr", "end_reason")} | {"seed": seed, "steps": env.unwrapped.t}
            )
            res = aggregate(finals)
            bar.set_postfix(sr=f"{res.sr:.0f}", tr=f"{res.tr:.0f}", cr=f"{res.cr:.0f}")
    finally:
        env.close()
    return aggregate(finals), finals


def eval_lerobot_policy(
    policy_path: str,
    splits: list[str],
    image_size: int,
    n_episodes: int,
    batch_size: int,
    device: str,
    start_seed: int = 0,
    detector: str = "sim",
    phrasing: str = "train",
    videos_dir: Path | None = None,
    max_videos: int = 0,
    episode_length: int = 300,
    pixel_detector: str = "none",
    tvbi_boxes: str = "referred",
) -> dict[str, tuple[BenchResult, list[dict]]]:
    """Evaluates a pretrained LeRobot policy on each split's val suite through ``lerobot_eval.eval_policy``.

    ``tvbi_boxes="ground_truth"`` overrides the checkpoint's switch and turns the env's ``expose_target_box`` on."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    from lerobot_refertrack.sim.config import EvtTrackEnvConfig

    policy_cfg = PreTrainedConfig.from_pretrained(policy_path)
    policy_cfg.pretrained_path = policy_path
    policy_cfg.device = device
    if tvbi_boxes != "referred":  # the override of the checkpoint's switch (validated there)
        if not hasattr(policy_cfg, "set_tvbi_boxes"):
            raise ValueError(f"tvbi_boxes={tvbi_boxes!r} needs a refertrack checkpoint, got a {policy_cfg.type!r} one")
        policy_cfg.set_tvbi_boxes(tvbi_boxes)
    gt_boxes = tvbi_boxes == "ground_truth"
    if gt_boxes and pixel_detector != "none":
        raise ValueError(
            f"tvbi_boxes='ground_truth' reads the target's row of the env's catalog; it cannot be combined with the "
            f"pixel detector {pixel_detector!r}, whose catalog is another"
        )
    out = {}
    for split in splits:
        env_cfg = EvtTrackEnvConfig(
            task=split,
            image_size=image_size,
            detector=detector,
            phrasing=phrasing,
            episode_length=episode_length,
            expose_target_box=gt_boxes,
            expose_free_space=bool(getattr(policy_cfg, "needs_free_space", False)),  # steer_free_space ground_truth
        )
        vec = env_cfg.create_envs(batch_size)[env_cfg.type][0]
        try:
            policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
            policy.eval()
            pre, post = make_pre_post_processors(
                policy_cfg=policy_cfg,
                pretrained_path=policy_path,
                preprocessor_overrides={"device_processor": {"device": device}},
            )
            if pixel_detector != "none":  # the catalog from pixels, as on a robot (policy/processor_detector.py)
                from lerobot_refertrack.policy.processor_detector import use_pixel_detector

                use_pixel_detector(policy, pre, pixel_detector, policy_cfg.num_slots)
            env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
            with torch.no_grad():
                eval_policy(
                    vec,
                    policy,
                    env_pre,
                    env_post,
                    pre,
                    post,
                    n_episodes=n_episodes,
                    max_episodes_rendered=max_videos if videos_dir else 0,
                    videos_dir=(videos_dir / split) if videos_dir else None,
                    start_seed=start_seed,
                )
            finals = collect_finals(vec, start_seed, n_episodes)
        finally:
            vec.close()
        out[split] = (aggregate(finals), finals)
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The arguments, validated before anything runs: a bad one exits 2 with one line on stderr."""
    from lerobot_refertrack.baselines import BASELINES
    from lerobot_refertrack.sim.env import MIN_IMAGE_SIZE

    ap = ArgumentParser(prog="refertrack-eval", description="EVT-Bench SR / TR / CR per split on evt_track")
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy-path", help="a pretrained LeRobot policy directory or hub id")
    who.add_argument("--baseline", choices=sorted(BASELINES), help="a baseline of lerobot_refertrack/baselines")
    ap.add_argument("--splits", default="STT,DT,AT", help="comma-separated splits among STT, DT, AT")
    ap.add_argument("--image-size", type=int, default=384, help="camera side in pixels (the CPU setups use 128)")
    ap.add_argument("--n-episodes", type=int, default=100, help="episodes per split (the val suites hold 100)")
    ap.add_argument("--batch-size", type=int, default=1, help="sub-envs of the vector env (policies only)")
    ap.add_argument("--device", default="cpu", help="torch device for the policy")
    ap.add_argument(
        "--detector",
        default="sim",
        help="'sim' (the noisy detector + ByteTrack the data was collected with; default), 'gt' (ground truth: "
        "label tables 'gt detector') or 'module:attr'",
    )
    ap.add_argument(
        "--pixel-detector",
        default="none",
        help="'hog', 'yolo_evt' or 'yolo:<weights>[@px]': the policy's preprocessor builds the catalog from pixels "
        "(as on a robot) instead of taking the env's",
    )
    ap.add_argument(
        "--tvbi-boxes",
        default="referred",
        choices=("referred", "ground_truth"),
        help="what the policy feeds back as TVBI boxes: the rows it referred to (default) or the target's "
        "ground-truth catalog box (the paper's ablation; the env then exposes it)",
    )
    ap.add_argument("--phrasing", default="train", choices=("train", "heldout"), help="instruction phrasing set")
    ap.add_argument("--episode-length", type=int, default=300, help="step cap (EVT-Bench: 300; lower for smoke runs)")
    ap.add_argument("--method", default=None, help="row label of the table (default: the baseline or 'policy')")
    ap.add_argument("--output", type=Path, default=None, help="write the per-episode final infos here (JSON)")
    ap.add_argument("--videos-dir", type=Path, default=None, help="write up to --max-videos mp4s per split here")
    ap.add_argument("--max-videos", type=int, default=2, help="videos per split when --videos-dir is given")
    args = ap.parse_args(argv)
    args.splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    bad = [s for s in args.splits if s not in SPLITS]
    if bad or not args.splits:
        ap.error(f"--splits: unknown splits {bad or args.splits!r}; expected a comma-separated subset of {SPLITS}")
    for name, low in (("image_size", MIN_IMAGE_SIZE), ("n_episodes", 1), ("batch_size", 1), ("episode_length", 1)):
        if getattr(args, name) < low:
            ap.error(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(args, name)}")
    if args.max_videos < 0:
        ap.error(f"--max-videos must be >= 0, got {args.max_videos}")
    if args.detector not in ("gt", "sim") and ":" not in args.detector:
        ap.error(f"--detector: unknown {args.detector!r}; expected 'sim', 'gt' or 'module:attr'")
    if args.pixel_detector != "none":
        from lerobot_refertrack.perception.detector import check_detector_spec

        checked(ap, lambda: check_detector_spec(args.pixel_detector, "--pixel-detector"))
    if args.tvbi_boxes != "referred":
        if args.baseline:
            ap.error(f"--tvbi-boxes {args.tvbi_boxes} is a policy switch; --baseline {args.baseline} has no TVBI")
        if args.pixel_detector != "none":
            ap.error(
                f"--tvbi-boxes {args.tvbi_boxes} reads the target's row of the env's catalog; it cannot be combined "
                f"with --pixel-detector {args.pixel_detector}"
            )
    if args.method is None:
        args.method = args.baseline or "policy"
        if args.tvbi_boxes == "ground_truth":
            args.method += " (TVBI from gt boxes)"
    if args.detector == "gt":
        args.method += " (gt detector)"
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.baseline:
        res = {
            s: run_baseline(
                args.baseline, s, args.n_episodes, args.image_size, args.detector, episode_length=args.episode_length
            )
            for s in args.splits
        }
    else:
        res = eval_lerobot_policy(
            args.policy_path,
            args.splits,
            args.image_size,
            args.n_episodes,
            args.batch_size,
            args.device,
            detector=args.detector,
            phrasing=args.phrasing,
            videos_dir=args.videos_dir,
            max_videos=args.max_videos,
            episode_length=args.episode_length,
            pixel_detector=args.pixel_detector,
            tvbi_boxes=args.tvbi_boxes,
        )
    print(format_table({s: r for s, (r, _) in res.items()}, method=args.method))
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        payload = {s: {"sr": r.sr, "tr": r.tr, "cr": r.cr, "episodes": f} for s, (r, f) in res.items()}
        args.output.write_text(json.dumps(payload, indent=1, default=str))


if __name__ == "__main__":
    main()
