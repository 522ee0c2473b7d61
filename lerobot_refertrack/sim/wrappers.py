"""Env wrappers for evaluation: record each episode's final info (SR / TR / CR) where LeRobot's eval cannot see it.

``lerobot-eval`` keeps only ``is_success`` and the rewards. ``FinalInfoRecorder`` keeps the whole final info of every
episode that really ended, with the seed it was reset with, and hands them over through ``env.call("pop_final_infos")``
(this works for sync and async vector envs alike).
"""

from __future__ import annotations

import gymnasium as gym

FINAL_KEYS = ("sr", "tr", "cr", "is_success", "end_reason", "action_clipped")  # of the last step's info, kept


class FinalInfoRecorder(gym.Wrapper):
    """Appends ``dict(final info, seed=reset seed)`` to a list at each termination or truncation."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._finals: list[dict] = []
        self._seed: int | None = None

    def reset(self, *, seed=None, options=None):
        self._seed = seed
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            keep = {k: v for k, v in info.items() if k in FINAL_KEYS}
            keep["seed"] = self._seed
            keep["steps"] = int(self.env.unwrapped.t)
            keep["instruction"] = self.env.unwrapped.task_description
            self._finals.append(keep)
        return obs, reward, terminated, truncated, info

    def pop_final_infos(self) -> list[dict]:
        out, self._finals = self._finals, []
        return out
