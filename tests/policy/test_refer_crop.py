"""refer_crop_prob: navigation windows zoomed into a window aimed at a random person, so the target need not be the
central box. The boxes land on the pixels they boxed, every label stays true, a cropped row trains the referral and
not the waypoints, only training crops, and bad values are refused."""

import pytest
import torch
from refertrack_testlib import IMG, INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.augment import crop_boxes, refer_crop

B, T, K = 64, 3, 4
COLOURS = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # one flat colour per person


def _scene(seed: int = 0):
    """B windows of T frames: three people as flat coloured boxes side by side on grey, the target (row 0) central."""
    gen = torch.Generator().manual_seed(seed)
    cat = torch.zeros(B, T, K, 4)
    valid = torch.zeros(B, T, K)
    images = torch.full((B, T, 3, IMG, IMG), 0.5)
    for p, x in enumerate((0.4, 0.1, 0.7)):  # the target in the middle, one person either side
        x = x + 0.05 * torch.rand(B, T, generator=gen)  # (B, T) they walk a little
        y = 0.2 + 0.1 * torch.rand(B, T, generator=gen)
        cat[:, :, p] = torch.stack([x, y, x + 0.2, y + 0.6], -1)
        valid[:, :, p] = 1
    for i in range(B):
        for j in range(T):
            for p in range(3):
                x1, y1, x2, y2 = (cat[i, j, p] * IMG).round().long().tolist()
                images[i, j, :, y1:y2, x1:x2] = COLOURS[p].view(3, 1, 1)
    target = cat[:, :, 0].clone()  # (B, T, 4)
    slot = torch.zeros(B, dtype=torch.long)
    return images, cat, valid, target, slot


def _centre_distance(boxes: torch.Tensor) -> torch.Tensor:
    return ((boxes[..., 0] + boxes[..., 2]) / 2 - 0.5).abs() + ((boxes[..., 1] + boxes[..., 3]) / 2 - 0.5).abs()


def test_crop_boxes_maps_into_the_window_and_drops_what_leaves_it():
    boxes = torch.tensor([[[0.3, 0.3, 0.5, 0.5], [0.0, 0.0, 0.15, 0.15], [0.2, 0.3, 0.4, 0.5], [0, 0, 0, 0]]])
    half = torch.tensor([0.5])  # the window [0.25, 0.75] x [0.25, 0.75]
    out, kept = crop_boxes(boxes, torch.tensor([0.25]), torch.tensor([0.25]), half, 0.5)
    torch.testing.assert_close(out[0, 0], torch.tensor([0.1, 0.1, 0.5, 0.5]))
    assert kept.tolist() == [[True, False, True, False]]  # box 1 is outside; box 3 was never seen
    torch.testing.assert_close(out[0, 2], torch.tensor([0.0, 0.1, 0.3, 0.5]))  # 0.75 of its width inside: clipped
    assert (out[0, 1] == 0).all() and (out[0, 3] == 0).all()


def test_the_boxes_land_on_the_pixels_they_boxed_in_every_frame():
    images, cat, valid, target, slot = _scene()
    rows = torch.ones(B, dtype=torch.bool)
    torch.manual_seed(0)
    im, c, v, tb, cropped = refer_crop(images, cat, valid, target, slot, rows, 1.0, (0.6, 0.9), 0.5)
    assert cropped.all()  # the central target always stays in the window
    assert im.shape == images.shape and not torch.equal(im, images)
    for i in range(0, B, 7):
        for j in range(T):
            for p in range(3):
                if v[i, j, p] == 0:
                    continue
                x1, y1, x2, y2 = c[i, j, p].tolist()
                # the middle of the mapped box shows that person's colour
                px = im[i, j, :, int((y1 + y2) / 2 * IMG), int((x1 + x2) / 2 * IMG)]
                torch.testing.assert_close(px, COLOURS[p], atol=0.05, rtol=0)
    torch.testing.assert_close(tb, c[:, :, 0])  # the history boxes move with the catalog
    assert (v[:, -1, 0] == 1).all()  # the label's row is still a real row


def test_crops_put_someone_else_in_the_middle_and_sometimes_the_target():
    images, cat, valid, target, slot = _scene(1)
    torch.manual_seed(1)
    _, c, v, _, _ = refer_crop(images, cat, valid, target, slot, torch.ones(B, dtype=torch.bool), 1.0, (0.6, 0.9), 0.5)
    before = _centre_distance(cat[:, -1]).argmin(-1)  # (B,) the most central row
    dist = _centre_distance(c[:, -1]).masked_fill(v[:, -1] == 0, 9.0)
    after = dist.argmin(-1)
    assert (before == 0).all()
    share = (after != 0).float().mean().item()
    assert 0.2 < share < 0.9, share  # the target is often not the most central any more, and not never


def test_only_the_chosen_rows_are_cropped_and_the_rest_are_untouched():
    images, cat, valid, target, slot = _scene(2)
    rows = torch.arange(B) % 2 == 0  # e.g. the navigation rows; odd rows are Refer-QA
    torch.manual_seed(2)
    im, c, v, tb, cropped = refer_crop(images, cat, valid, target, slot, rows, 0.5, (0.6, 0.9), 0.5)
    assert not cropped[~rows].any() and 0 < cropped.sum() < rows.sum()
    keep = ~cropped
    assert (
        torch.equal(im[keep], images[keep]) and torch.equal(c[keep], cat[keep]) and torch.equal(tb[keep], target[keep])
    )
    none = refer_crop(images, cat, valid, target, slot, rows, 0.0, (0.6, 0.9), 0.5)
    assert not none[-1].any() and none[0] is images


def test_a_target_that_would_leave_the_window_is_not_cropped():
    images, cat, valid, target, slot = _scene(3)
    cat[:, :, 0] = torch.tensor([0.0, 0.0, 0.08, 0.1])  # a small target in the corner, left of any window aimed right
    target = cat[:, :, 0].clone()
    slot[:] = 0
    torch.manual_seed(3)
    _, c, v, _, cropped = refer_crop(
        images, cat, valid, target, slot, torch.ones(B, dtype=torch.bool), 1.0, (0.6, 0.7), 0.5
    )
    assert (v[cropped, -1, 0] == 1).all()  # every cropped row still holds its target
    assert not cropped.all()  # and some rows were left as they were
    absent = torch.full((B,), K)  # <NO_EXIST> rows may always be cropped
    _, _, _, _, cropped_absent = refer_crop(
        images, cat, valid, target, absent, torch.ones(B, dtype=torch.bool), 1.0, (0.6, 0.7), 0.5
    )
    assert cropped_absent.all()


def _batch():
    ep = episode(0, 6, 3, K)
    return window_batch(ep, 5, 4, ep["slots"], 4, [*INSTRUCTIONS, INSTRUCTIONS[0]])


def test_cropped_rows_train_the_referral_and_not_the_waypoints():
    torch.manual_seed(0)
    policy = RefertrackPolicy(tiny_config(num_slots=K, refer_crop_prob=1.0)).train()
    loss, logs = policy.forward(_batch())
    assert logs["loss_waypoint"] == 0.0 and logs["loss_refer"] > 0
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.vision.parameters())
    policy.eval()  # evaluation never crops
    _, logs = policy.forward(_batch())
    assert logs["loss_waypoint"] > 0


@pytest.mark.parametrize(
    "override, message",
    [
        ({"refer_crop_prob": 1.5}, "refer_crop_prob"),
        ({"refer_crop_scale": (0.9, 0.6)}, "refer_crop_scale"),
        ({"refer_crop_scale": (0.0, 0.5)}, "refer_crop_scale"),
        ({"refer_crop_scale": (0.5,)}, "refer_crop_scale"),
        ({"refer_crop_min_visible": 0.0}, "refer_crop_min_visible"),
    ],
)
def test_bad_values_are_refused(override, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**override)


def test_a_feature_cache_cannot_be_cropped():
    with pytest.raises(ValueError, match="refer_crop_prob=0.5 crops the frames"):
        tiny_config(
            refer_crop_prob=0.5,
            feature_cache="x",
            freeze_vision_encoders=True,
            catalog_appearance="none",
            vision_backbone="hf",
        )
