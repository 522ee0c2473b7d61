"""The ready configs under configs/ parse into LeRobot's own train config, with the sizes they promise."""

from pathlib import Path

import draccus
import pytest
from lerobot.configs.train import TrainPipelineConfig

import lerobot_refertrack  # noqa: F401  (registers refertrack)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize(
    ("name", "preset", "llm"), [("train_tiny.json", "tiny", ""), ("train_paper.json", "paper", "Qwen/Qwen3-4B")]
)
def test_train_config_parses(name, preset, llm):
    cfg = draccus.parse(TrainPipelineConfig, config_path=CONFIGS / name, args=[])
    assert cfg.policy.type == "refertrack"
    assert cfg.policy.preset == preset
    assert cfg.policy.llm_name_or_path == llm
    if preset == "paper":
        assert (cfg.policy.history_len, cfg.policy.num_slots, cfg.policy.image_size) == (31, 20, 384)
    else:
        assert cfg.policy.image_size == 128 and cfg.policy.catalog_appearance == "roi"
