"""roi_crop_hw: each catalog box cut from the current frame's pixels (torchvision's roi_align), read by a small CNN
and added to the box's RoI token. It starts at zero (a checkpoint without crops loads and answers as before), it
reads the pixels inside its box and nothing outside, it learns, it streams and saves, and bad values are refused."""

import pytest
import torch
from refertrack_testlib import IMG, INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.vision import RoiCropEncoder

B, K, H, M = 2, 4, 4, 4
CROP = (8, 4)


def _policy(**switches) -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **switches))


def _batch(seed: int = 0) -> dict:
    ep = episode(seed, H, B, K, n_valid=3)
    ep["slots"][-1] = torch.tensor([0, 1])
    ep["valid"][-1, :, :2] = 1
    ep["boxes"][-1, :, :2] = torch.tensor([[0.1, 0.2, 0.4, 0.9], [0.5, 0.1, 0.8, 0.7]])
    return window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS)


def _randomized(encoder: RoiCropEncoder) -> RoiCropEncoder:
    torch.nn.init.normal_(encoder.out.weight, std=0.05)  # off its zero start, as after training
    return encoder


def test_a_checkpoint_without_crops_loads_and_answers_as_before():
    plain, cropped = _policy().eval(), _policy(roi_crop_hw=CROP).eval()
    missing, unexpected = cropped.load_state_dict(plain.state_dict(), strict=False)
    assert missing and all(name.startswith("vision.roi_crop.") for name in missing)
    assert not unexpected
    batch = _batch()
    with torch.no_grad():
        a, b = plain.predict_window(batch), cropped.predict_window(batch)
    torch.testing.assert_close(a["waypoints"], b["waypoints"])
    torch.testing.assert_close(a["refer_logits"], b["refer_logits"])


def test_a_crop_reads_its_box_and_nothing_outside():
    cfg = tiny_config(num_slots=K, roi_crop_hw=CROP)
    torch.manual_seed(0)
    enc = _randomized(RoiCropEncoder(cfg, 16)).eval()
    images = torch.rand(1, 3, IMG, IMG)
    boxes = torch.tensor([[[0.0, 0.0, 0.5, 0.5], [0.5, 0.5, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]]])  # (1, 3, 4)
    with torch.no_grad():
        base = enc(images, boxes)  # (1, 3, 16)
        changed = images.clone()
        changed[..., :12, :12] = 1.0 - changed[..., :12, :12]  # inside box 0 only, clear of the bilinear edge
        moved = enc(changed, boxes)
        flipped = enc(images.flip(-2), boxes)  # the same pixels upside down: the layout is read
    assert base.shape == (1, 3, 16)
    assert not torch.allclose(base[0, 0], moved[0, 0])
    torch.testing.assert_close(base[0, 1], moved[0, 1])
    assert torch.equal(base[0, 2], torch.zeros(16))  # a zero-area (padding) row
    assert not torch.allclose(base[0, 1], flipped[0, 1])


def test_the_crops_learn_and_stream(tmp_path):
    policy = _policy(roi_crop_hw=CROP, aux_attribute_loss_weight=1.0).train()
    batch = _batch()
    batch[schema.TARGET_ATTRS_KEY] = torch.zeros(B, H, len(schema.ATTRIBUTES), dtype=torch.long)
    loss, _ = policy.forward(batch)
    loss.backward()
    assert policy.vision.roi_crop.out.weight.grad.abs().sum() > 0  # the zero start still gets a gradient

    _randomized(policy.vision.roi_crop)
    policy.eval().reset()
    ep = episode(1, 2, B, K, n_valid=K)
    obs = {
        schema.IMAGE_KEY: ep["images"][0],
        schema.CATALOG_BOXES_KEY: ep["boxes"][0],
        schema.CATALOG_VALID_KEY: ep["valid"][0],
        schema.STATE_KEY: ep["state"][0],
        schema.TASK_KEY: INSTRUCTIONS,
    }
    action = policy.select_action(obs)
    assert action.shape == (B, 3) and torch.isfinite(action).all()

    policy.save_pretrained(tmp_path)
    loaded = RefertrackPolicy.from_pretrained(tmp_path).eval()
    assert tuple(loaded.config.roi_crop_hw) == CROP
    loaded.reset()
    torch.testing.assert_close(loaded.select_action(obs), action)


def test_bad_crop_values_are_refused():
    with pytest.raises(ValueError, match="roi_crop_hw must be"):
        tiny_config(roi_crop_hw=(1, 8))
    with pytest.raises(ValueError, match="roi_crop_hw must be"):
        tiny_config(roi_crop_hw=(16,))
    with pytest.raises(ValueError, match="needs catalog_appearance='roi'"):
        tiny_config(roi_crop_hw=CROP, catalog_appearance="none", aux_attribute_loss_weight=0.0)
    with pytest.raises(ValueError, match="roi_crop_channels must be"):
        tiny_config(roi_crop_hw=CROP, roi_crop_channels=(8, 0))
