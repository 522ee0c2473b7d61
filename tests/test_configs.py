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
        assert (cfg.policy.history_len, cfg.policy.num_slots, cfg.policy.image_size) == (32, 20, 384)  # H=31 + current
    else:
        assert cfg.policy.image_size == 128 and cfg.policy.catalog_appearance == "roi"


def test_every_simulated_instruction_and_question_fits_the_tiny_preset():
    """The tiny preset's instruction limit holds every text our generators write (longer ones raise in training)."""
    import numpy as np

    from lerobot_refertrack import schema
    from lerobot_refertrack.data.captions import attribute_values, caption_from_attributes
    from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig
    from lerobot_refertrack.policy.tokenizer import build_tokenizer
    from lerobot_refertrack.sim.instructions import PHRASINGS, choose_named, make_instruction

    cfg = RefertrackConfig(preset="tiny", device="cpu")
    tok = build_tokenizer(cfg.tokenizer_source, cfg.tiny_vocab or [], cfg.num_slots)
    rng = np.random.default_rng(0)
    texts = []
    for _ in range(3000):
        ids = np.array([rng.integers(c) for c in schema.ATTRIBUTE_CARDINALITY])
        texts.append(schema.REFER_QA_PROMPT.format(caption=caption_from_attributes(ids, rng)))
        attrs = attribute_values(ids)
        for phrasing in PHRASINGS:
            texts.append(make_instruction(attrs, choose_named(attrs, rng), rng, phrasing))
    lengths = [len(tok(t, add_special_tokens=False)["input_ids"]) for t in texts]
    longest = texts[int(np.argmax(lengths))]
    assert max(lengths) <= cfg.max_instruction_tokens, (max(lengths), longest)
