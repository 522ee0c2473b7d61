"""Shared fixtures: one small env per split, built once per test session (the model and renderers are reused)."""

import gymnasium as gym
import pytest

import lerobot_refertrack.sim  # noqa: F401  (registers the gym ids)


@pytest.fixture(scope="session")
def make_env():
    cache = {}

    def _make(split: str = "DT", **kwargs):
        key = (split, tuple(sorted(kwargs.items())))
        if key not in cache:
            cache[key] = gym.make(f"gym_evt_track/{split}", image_size=kwargs.pop("image_size", 96), **kwargs)
        return cache[key]

    yield _make
    for env in cache.values():
        env.close()
