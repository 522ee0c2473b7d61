"""Bad input gets a clear error (or documented handling), never a crash deep inside torch."""

import numpy as np
import pytest
import torch
from refertrack_testlib import IMG, INSTRUCTIONS, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy, make_refertrack_pre_post_processors

K = 4


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K)).eval()


@pytest.fixture(scope="module")
def pre(policy):
    return make_refertrack_pre_post_processors(policy.config)[0]


def _obs(boxes, valid=None, task=INSTRUCTIONS[0]):
    obs = {schema.IMAGE_KEY: torch.rand(3, IMG, IMG), schema.CATALOG_BOXES_KEY: boxes, "task": task}
    if valid is not None:
        obs[schema.CATALOG_VALID_KEY] = valid
    return obs


def test_nan_box_is_an_error(pre, policy):
    boxes = torch.tensor([[0.1, 0.1, 0.3, 0.5], [float("nan"), 0.2, 0.3, 0.4]])
    with pytest.raises(ValueError, match="not finite"):
        pre(_obs(boxes))
    with pytest.raises(ValueError, match="not finite"):  # straight into the policy too
        bad = torch.zeros(1, K, 4)
        bad[0, 1] = float("nan")
        policy.select_action({**_obs(bad[0]), schema.CATALOG_VALID_KEY: torch.ones(1, K)})


def test_inverted_box_is_an_error(pre):
    with pytest.raises(ValueError, match="inverted"):
        pre(_obs(torch.tensor([[0.5, 0.1, 0.3, 0.5]]), torch.ones(1)))


def test_pixel_coordinates_are_an_error(pre):
    with pytest.raises(ValueError, match="normalized"):
        pre(_obs(torch.tensor([[10.0, 20.0, 50.0, 90.0]]), torch.ones(1)))


def test_more_than_k_boxes_keeps_the_k_largest(pre):
    sizes = [0.1, 0.5, 0.2, 0.4, 0.3, 0.05]  # 6 boxes > K = 4
    boxes = np.array([[0.0, 0.0, s, s] for s in sizes], dtype=np.float32)
    out = pre(_obs(boxes))
    got = out[schema.CATALOG_BOXES_KEY]
    assert got.shape == (1, K, 4)
    assert torch.allclose(got[0, :, 2], torch.tensor([0.5, 0.4, 0.3, 0.2]))
    assert torch.equal(out[schema.CATALOG_VALID_KEY], torch.ones(1, K))


def test_chosen_track_id_is_exposed(pre, policy):
    policy.reset()
    obs = _obs(torch.tensor([[0.1, 0.1, 0.2, 0.6], [0.5, 0.1, 0.7, 0.9]]))
    obs[schema.CATALOG_TRACK_ID_KEY] = torch.tensor([11, 42])
    batch = pre(obs)
    policy.select_action(batch)
    out = policy.last_output
    assert batch[schema.CATALOG_TRACK_ID_KEY].tolist() == [[42, 11, -1, -1]]  # cut/padded by area: 42 is larger
    expected = {0: 42, 1: 11, K: -1}[int(out["slot"][0])]
    assert out["track_id"].tolist() == [expected]
    policy.reset()


def test_fewer_boxes_are_padded_and_batched(pre):
    out = pre(_obs(torch.tensor([[0.1, 0.1, 0.2, 0.6]])))
    assert out[schema.CATALOG_BOXES_KEY].shape == (1, K, 4)
    assert out[schema.CATALOG_VALID_KEY].tolist() == [[1.0, 0.0, 0.0, 0.0]]
    assert out[schema.CATALOG_TRACK_ID_KEY].tolist() == [[-1, -1, -1, -1]]


def test_empty_catalog_answers_no_exist_and_stops(pre, policy):
    policy.reset()
    batch = pre(_obs(np.zeros((0, 4), dtype=np.float32)))
    assert batch[schema.CATALOG_VALID_KEY].sum() == 0
    action = policy.select_action(batch)
    assert policy.last_output["slot"].tolist() == [K]  # only <NO_EXIST> is allowed
    assert torch.equal(action, torch.zeros(1, 3))  # fallback-stop
    assert torch.equal(policy.last_output["box"], torch.zeros(1, 4))
    policy.reset()


def test_too_long_instruction_is_an_error(pre, policy):
    long = "follow the person " * 20
    with pytest.raises(ValueError, match="max_instruction_tokens=16"):
        pre(_obs(torch.zeros(0, 4), task=long))
    with pytest.raises(ValueError, match="more than max_instruction_tokens"):
        policy.select_action(
            {schema.IMAGE_KEY: torch.rand(1, 3, IMG, IMG), schema.CATALOG_BOXES_KEY: torch.zeros(1, K, 4), "task": long}
        )


def test_wrong_catalog_size_into_the_policy(policy):
    with pytest.raises(ValueError, match="expected num_slots=4"):
        policy.select_action(
            {schema.IMAGE_KEY: torch.rand(1, 3, IMG, IMG), schema.CATALOG_BOXES_KEY: torch.zeros(1, 6, 4), "task": "go"}
        )


def test_missing_instruction_and_nan_image(policy):
    with pytest.raises(ValueError, match="instruction"):
        policy.select_action(
            {schema.IMAGE_KEY: torch.rand(1, 3, IMG, IMG), schema.CATALOG_BOXES_KEY: torch.zeros(1, K, 4)}
        )
    img = torch.rand(1, 3, IMG, IMG)
    img[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.select_action({schema.IMAGE_KEY: img, schema.CATALOG_BOXES_KEY: torch.zeros(1, K, 4), "task": "go"})


@pytest.mark.parametrize(
    "field,value,allowed",
    [
        ("preset", "huge", "paper"),
        ("vision_backbone", "resnet", "cnn"),
        ("catalog_appearance", "color", "roi"),
        ("refer_readout", "mlp", "pointer"),
        ("stage", 3, "1, 2"),
    ],
)
def test_config_errors_name_the_field_and_allowed_values(field, value, allowed):
    with pytest.raises(ValueError, match=rf"{field} must be one of .*{allowed}.*got"):
        RefertrackConfig(**{"preset": "tiny", "device": "cpu", field: value})


def test_unknown_words_and_aux_without_roi():
    with pytest.raises(ValueError, match="aux_attribute_loss_weight > 0 needs catalog_appearance='roi'"):
        RefertrackConfig(preset="tiny", device="cpu", catalog_appearance="none", aux_attribute_loss_weight=1.0)
    cfg = RefertrackConfig(preset="tiny", device="cpu", catalog_appearance="none")  # aux follows RoI off
    assert cfg.aux_attribute_loss_weight == 0.0


def test_a_full_catalog_keeps_its_row_order(pre):
    boxes = torch.tensor([[0.0, 0.0, 0.1, 0.1], [0.0, 0.0, 0.5, 0.5], [0.2, 0.2, 0.3, 0.3], [0.0, 0.0, 0.0, 0.0]])
    out = pre(_obs(boxes, torch.tensor([1.0, 1.0, 1.0, 0.0])))
    assert torch.equal(out[schema.CATALOG_BOXES_KEY][0], boxes)  # slot k is still row k of the env's catalog


def test_the_dataset_flat_catalog_and_the_env_rows_give_the_same_batch(pre):
    """The catalog step reads the dataset's (4K,) layout and the env's (K, 4) rows alike, batched or not."""
    gen = torch.Generator().manual_seed(1)
    rows = torch.rand(K, 4, generator=gen) * 0.4
    rows[:, 2:] += 0.5  # x2 > x1, y2 > y1
    valid, tid = torch.tensor([1.0, 1.0, 0.0, 1.0]), torch.tensor([3, 9, -1, 4])
    img = torch.rand(3, IMG, IMG, generator=gen)
    outs = []
    for boxes in (rows, schema.catalog_boxes_flat(rows), rows[None], schema.catalog_boxes_flat(rows)[None]):
        batched = boxes.dim() == 3 or (boxes.dim() == 2 and boxes.shape[-1] != 4)
        obs = {
            schema.IMAGE_KEY: img[None] if batched else img,
            schema.CATALOG_BOXES_KEY: boxes,
            schema.CATALOG_VALID_KEY: valid[None] if batched else valid,
            schema.CATALOG_TRACK_ID_KEY: tid[None] if batched else tid,
            "task": INSTRUCTIONS[0],
        }
        outs.append(pre(obs))
    for out in outs:
        assert out[schema.CATALOG_BOXES_KEY].shape == (1, K, 4)
        assert torch.equal(out[schema.CATALOG_BOXES_KEY][0], rows * valid[:, None])
        assert out[schema.CATALOG_TRACK_ID_KEY].tolist() == [[3, 9, -1, 4]]
    # a training window (B, T, 4K), as LeRobot's loader gives it, becomes (B, T, K, 4)
    window = schema.catalog_boxes_flat(rows).expand(2, 3, 4 * K)
    window_obs = {
        schema.IMAGE_KEY: img.expand(2, 3, 3, IMG, IMG),
        schema.CATALOG_BOXES_KEY: window,
        schema.CATALOG_VALID_KEY: valid.expand(2, 3, K),
        "task": INSTRUCTIONS[:2],
    }
    out = pre(window_obs)
    assert out[schema.CATALOG_BOXES_KEY].shape == (2, 3, K, 4) and torch.equal(
        out[schema.CATALOG_BOXES_KEY][1, 2], rows
    )


def test_a_catalog_in_neither_layout_names_both(pre):
    with pytest.raises(ValueError, match=r"rows \(\.\.\., N, 4\) or flat \(\.\.\., 4K\) with K=num_slots=4"):
        pre(_obs(torch.zeros(1, 10)))
    with pytest.raises(ValueError, match="num_slots >= 2"):
        make_refertrack_pre_post_processors(tiny_config(num_slots=1))


def test_config_takes_the_dataset_flat_or_the_env_rows_catalog_feature():
    from lerobot.configs import FeatureType, PolicyFeature

    cfg = tiny_config(num_slots=K)
    for shape in ((K, 4), (4 * K,)):
        cfg.input_features[schema.CATALOG_BOXES_KEY] = PolicyFeature(type=FeatureType.STATE, shape=shape)
        cfg.validate_features()
    cfg.input_features[schema.CATALOG_BOXES_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(4 * (K + 1),))
    with pytest.raises(
        ValueError, match=r"has shape \(20,\), expected the env's rows \(num_slots=4, 4\) or .* \(16,\)"
    ):
        cfg.validate_features()
