"""A trained refertrack policy on ``evt_track`` observations: the glue that ``refertrack-bench eval`` and
``refertrack-dagger`` share (``lerobot-eval``'s own steps: LeRobot's observation conversion, the saved processors,
``select_action``, the postprocessor).

    runner = PolicyRunner("outputs/train/refertrack_tiny/checkpoints/last/pretrained_model")  # tvbi_boxes="referred"
    # switches={"fallback_stop": False, ...}: evaluation-only config fields set on the loaded policy
    runner.reset()                                        # at every episode start of the batch
    actions, slots = runner.act(batched_obs, [instruction] * B)   # (B, 3) float32, (B,) int64 (K = <NO_EXIST>)
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation
from lerobot.policies.factory import make_pre_post_processors

from lerobot_refertrack import schema
from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy


def batched(obs: dict) -> dict:
    """A single env's observation with a leading batch axis, as a vector env returns it."""
    return {k: batched(v) if isinstance(v, dict) else np.asarray(v)[None] for k, v in obs.items()}


class PolicyRunner:
    """Loads a saved policy with its processors once; ``act`` runs one streaming step for a batch of sub-envs."""

    def __init__(
        self, policy_path: str, device: str = "cpu", tvbi_boxes: str = "referred", switches: dict | None = None
    ) -> None:
        self.policy = RefertrackPolicy.from_pretrained(policy_path)
        self.policy.config.set_tvbi_boxes(tvbi_boxes)  # "ground_truth" needs the env's expose_target_box
        for key, value in (switches or {}).items():  # evaluation-only fields (bench.eval.EVAL_SWITCHES): no weights
            setattr(self.policy.config, key, value)
        self.policy.config.check_evaluation_fields()
        self.policy.to(device).eval()
        self.pre, self.post = make_pre_post_processors(
            self.policy.config,
            pretrained_path=policy_path,
            preprocessor_overrides={"device_processor": {"device": device}},
        )

    @property
    def num_slots(self) -> int:
        return int(self.policy.config.num_slots)

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: dict, tasks: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """obs: a vector env's batched observation (B leading); tasks: B instructions -> actions (B, 3), slots (B,)."""
        batch = preprocess_observation(obs)  # pixels -> observation.images.front, catalog.* -> observation.catalog.*
        n = batch[schema.IMAGE_KEY].shape[0]
        if len(tasks) != n:
            raise ValueError(f"need one instruction per sub-env: {n} observations, {len(tasks)} instructions")
        batch[schema.TASK_KEY] = list(tasks)
        with torch.inference_mode():
            action = self.post(self.policy.select_action(self.pre(batch)))
        slots = self.policy.last_output["slot"].reshape(-1).cpu().numpy().astype(np.int64)
        return action.cpu().numpy().astype(np.float32).reshape(n, -1), slots
