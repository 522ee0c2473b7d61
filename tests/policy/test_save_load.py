"""save_pretrained/from_pretrained of the policy and its processors give identical tokenization and actions."""

import json

import torch
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from refertrack_testlib import IMG, INSTRUCTIONS, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy, make_refertrack_pre_post_processors
from lerobot_refertrack.policy.modeling_refertrack import LANG_TOKENS_KEY
from lerobot_refertrack.policy.processor_refertrack import RefertrackInstructionProcessorStep

K = 4


def _raw_obs(seed: int) -> dict:
    gen = torch.Generator().manual_seed(seed)
    xy = torch.rand(3, 2, generator=gen) * 0.5
    return {
        schema.IMAGE_KEY: torch.rand(3, IMG, IMG, generator=gen),
        schema.STATE_KEY: torch.zeros(3),
        schema.CATALOG_BOXES_KEY: torch.cat([xy, xy + 0.3], dim=1).numpy(),
        "task": INSTRUCTIONS[seed % 2],
    }


def _rollout(policy, pre, post, steps=4):
    policy.reset()
    return torch.stack([post(policy.select_action(pre(_raw_obs(s)))) for s in range(steps)])


def test_policy_and_processors_round_trip(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config(num_slots=K)
    policy = RefertrackPolicy(cfg).eval()
    pre, post = make_refertrack_pre_post_processors(cfg)
    before = _rollout(policy, pre, post)
    assert before.shape == (4, 1, 3)

    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["preset"] == "tiny" and saved["tiny_vocab"] and saved["history_len"] == cfg.history_len

    loaded = RefertrackPolicy.from_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(tmp_path, "policy_preprocessor.json")
    post2 = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        "policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    assert [s.__class__.__name__ for s in pre2.steps] == [s.__class__.__name__ for s in pre.steps]
    # LeRobot's eval/rollout/fine-tune overrides address the built-in steps by registry name
    PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        "policy_preprocessor.json",
        overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
            "normalizer_processor": {"stats": None},
        },
    )
    after = _rollout(loaded, pre2, post2)
    assert torch.equal(before, after)  # bit-identical actions
    obs = _raw_obs(1)
    assert torch.equal(pre(obs)[LANG_TOKENS_KEY], pre2(obs)[LANG_TOKENS_KEY])


def test_config_round_trip_is_stable(tmp_path):
    cfg = RefertrackConfig(preset="tiny", device="cpu", catalog_appearance="none", history_len=5)
    cfg._save_pretrained(tmp_path)
    again = RefertrackConfig.from_pretrained(tmp_path)
    for name in ("catalog_appearance", "history_len", "num_slots", "refer_readout", "vision_backbone", "tiny_vocab"):
        assert getattr(again, name) == getattr(cfg, name), name
    assert again.catalog_appearance == "none" and again.refer_readout == "pointer" and again.history_len == 5
    paper = RefertrackConfig(device="cpu")
    assert (paper.llm_name_or_path, paper.history_len, paper.num_slots, paper.refer_readout) == (
        "Qwen/Qwen3-4B",
        32,  # the paper's H = 31 history frames + the current one
        20,
        "token",
    )
    assert paper.observation_delta_indices == list(range(-31, 1)) and paper.action_delta_indices == list(range(8))


def test_policy_and_processor_token_ids_agree():
    cfg = tiny_config(num_slots=K)
    policy = RefertrackPolicy(cfg)
    step = RefertrackInstructionProcessorStep(
        tokenizer_name=cfg.tokenizer_source, vocab=cfg.tiny_vocab, num_slots=K, max_length=cfg.max_instruction_tokens
    )
    for text in INSTRUCTIONS + [schema.REFER_QA_PROMPT.format(caption="a man in a red jacket")]:
        ids = step.tokenizer(text, add_special_tokens=False)["input_ids"]
        assert ids == policy.tokenizer(text, add_special_tokens=False)["input_ids"]
        assert policy.tokenizer.unk_token_id not in ids, text  # the vocabulary covers instructions and the QA prompt


def test_normalizer_never_sees_catalog_or_labels():
    cfg = tiny_config(num_slots=K)
    pre, _ = make_refertrack_pre_post_processors(cfg)
    names = [s.__class__.__name__ for s in pre.steps]
    assert names[:2] == ["RenameObservationsProcessorStep", "AddBatchDimensionProcessorStep"]
    norm = pre.steps[-1]
    assert schema.CATALOG_BOXES_KEY not in norm.features and schema.CATALOG_VALID_KEY not in norm.features
    assert schema.IMAGE_KEY in norm.features


def test_tiny_vocabulary_covers_the_simulator_instructions():
    from lerobot_refertrack.sim.instructions import instruction_vocabulary

    tok = RefertrackPolicy(tiny_config(num_slots=K)).tokenizer
    words = sorted(instruction_vocabulary()) + ["follow", "track", "pursue", "chase", "go", "after", "walk", "stay"]
    words += [w for values in schema.ATTRIBUTES.values() for w in values]
    unknown = [w for w in words if tok.unk_token_id in tok(w, add_special_tokens=False)["input_ids"]]
    assert not unknown
    # and the Refer-QA prompts of the data tools' captions
    import numpy as np

    from lerobot_refertrack.data.captions import caption_from_attributes

    rng = np.random.default_rng(0)
    for _ in range(50):
        attrs = np.array([rng.integers(c) for c in schema.ATTRIBUTE_CARDINALITY])
        prompt = schema.REFER_QA_PROMPT.format(caption=caption_from_attributes(attrs, rng))
        assert tok.unk_token_id not in tok(prompt, add_special_tokens=False)["input_ids"], prompt
