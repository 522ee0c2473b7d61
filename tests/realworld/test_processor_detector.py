"""The detector step: chosen by the config, saved and loaded with the preprocessor, skips a given catalog."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from rw_helpers import small_checkpoint, small_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackConfig, make_refertrack_pre_post_processors
from lerobot_refertrack.policy.processor_detector import (
    DETECTOR_STEP_NAME,
    RefertrackDetectorProcessorStep,
    frame_to_uint8,
)


def _frame(seed: int = 0, size: int = 64) -> torch.Tensor:
    img = np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)
    return torch.from_numpy(img).permute(2, 0, 1).float() / 255.0


def _names(pipeline) -> list[str]:
    return [type(s).__name__ for s in pipeline.steps]


def test_config_field_chooses_the_step():
    pre_none, _ = make_refertrack_pre_post_processors(small_config(detector="none"))
    pre_hog, _ = make_refertrack_pre_post_processors(small_config(detector="hog"))
    assert "RefertrackDetectorProcessorStep" not in _names(pre_none)
    names = _names(pre_hog)
    assert names.index("RefertrackDetectorProcessorStep") < names.index("RefertrackCatalogProcessorStep")
    with pytest.raises(ValueError, match="detector must be 'none', 'hog', 'yolo'"):
        RefertrackConfig(preset="tiny", detector="ssd")
    with pytest.raises(ValueError, match="cannot see pixels"):
        RefertrackConfig(preset="tiny", detector="sim")


def test_saved_and_loaded_with_the_checkpoint(tmp_path):
    path = small_checkpoint(tmp_path / "ckpt", detector="hog")
    saved = json.loads((path / "policy_preprocessor.json").read_text())
    entry = next(s for s in saved["steps"] if s.get("registry_name") == DETECTOR_STEP_NAME)
    assert entry["config"] == {"detector": "hog", "num_slots": 4, "replace_catalog": False}
    loaded = PolicyProcessorPipeline.from_pretrained(path, config_filename="policy_preprocessor.json")
    step = next(s for s in loaded.steps if isinstance(s, RefertrackDetectorProcessorStep))
    assert (step.detector, step.num_slots) == ("hog", 4)
    batch = loaded({schema.IMAGE_KEY: _frame(), "task": "Follow the man"})  # pixels alone
    assert batch[schema.CATALOG_BOXES_KEY].shape == (1, 4, 4)
    assert batch[schema.CATALOG_TRACK_ID_KEY].shape == (1, 4)


def test_a_given_catalog_is_kept_unless_replace():
    boxes = torch.tensor([[0.1, 0.1, 0.3, 0.6], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    obs = {schema.IMAGE_KEY: _frame().unsqueeze(0), schema.CATALOG_BOXES_KEY: boxes.unsqueeze(0)}
    keep = RefertrackDetectorProcessorStep(detector="hog", num_slots=4)
    assert keep.observation(dict(obs))[schema.CATALOG_BOXES_KEY] is obs[schema.CATALOG_BOXES_KEY]
    replace = RefertrackDetectorProcessorStep(detector="hog", num_slots=4, replace_catalog=True)
    out = replace.observation(dict(obs))
    assert out[schema.CATALOG_BOXES_KEY].shape == (1, 4, 4)
    assert not torch.equal(out[schema.CATALOG_BOXES_KEY], obs[schema.CATALOG_BOXES_KEY])  # HOG sees no one in noise


def test_one_tracker_per_row_and_reset():
    step = RefertrackDetectorProcessorStep(detector="hog", num_slots=4)
    step.observation({schema.IMAGE_KEY: torch.stack([_frame(0), _frame(1)])})
    assert len(step._trackers) == 2
    calls = []
    for t in step._trackers:
        t.reset = lambda t=t: calls.append(t)
    step.reset()
    assert len(calls) == 2


def test_bad_inputs_name_the_problem():
    step = RefertrackDetectorProcessorStep(detector="hog", num_slots=4)
    with pytest.raises(ValueError, match="needs 'observation.images.front'"):
        step.observation({})
    with pytest.raises(ValueError, match="one frame per row"):
        step.observation({schema.IMAGE_KEY: torch.zeros(1, 2, 3, 8, 8)})
    with pytest.raises(ValueError, match="needs a pixel detector"):
        RefertrackDetectorProcessorStep(detector="none")


def test_frame_to_uint8_is_exact():
    img = np.random.default_rng(3).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    back = frame_to_uint8(torch.from_numpy(img).permute(2, 0, 1).float() / 255.0)
    np.testing.assert_array_equal(back, img)


def test_refertrack_eval_refuses_a_bad_pixel_detector(capsys):
    from lerobot_refertrack.sim.evaluate import main

    with pytest.raises(SystemExit) as info:
        main(["--policy-path", "x", "--splits", "DT", "--pixel-detector", "sim"])
    assert info.value.code == 2 and "cannot see pixels" in capsys.readouterr().err
