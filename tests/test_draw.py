import numpy as np
import pytest

from lerobot_refertrack.perception.draw import CHOSEN_COLOUR, SLOT_COLOUR, draw_catalog, draw_free_space


def test_draw_marks_the_chosen_slot_and_skips_padding():
    frame = np.zeros((40, 40, 3), np.uint8)
    boxes = np.array([[0.1, 0.1, 0.4, 0.9], [0.6, 0.2, 0.9, 0.8], [0.0, 0.0, 1.0, 1.0]], np.float32)
    valid = np.array([1, 1, 0], np.float32)
    img = draw_catalog(frame, boxes, valid, chosen=1, scale=2)
    assert img.shape == (80, 80, 3)
    assert tuple(img[40, 8]) == SLOT_COLOUR  # left edge of slot 0: x1 = 0.1 * 80
    assert (img[30:50, 48] == CHOSEN_COLOUR).all(axis=1).any()  # left edge of the chosen slot 1: x1 = 0.6 * 80
    assert not (img[:, 0] == SLOT_COLOUR).all(axis=1).any()  # the padding row (full frame) is not drawn


def test_draw_rejects_a_bad_frame():
    with pytest.raises(ValueError, match="uint8"):
        draw_catalog(np.zeros((8, 8, 3), np.float32), np.zeros((1, 4)), np.zeros(1))


def test_free_space_bars_grow_with_nearness_and_bad_values_are_refused():
    img = np.zeros((60, 160, 3), np.uint8)
    draw_free_space(img, np.array([0.0, 2.0, 4.0, 9.0]), 4.0)  # 4 columns, 40 px each; the strip is 12 px
    painted = (img.sum(-1) > 0).sum(0)  # (W,) painted pixels per image column
    assert painted[10] == 12 and painted[50] == 6 and painted[90] == 0 and painted[130] == 0
    assert (img[:48] == 0).all()  # only the bottom strip
    with pytest.raises(ValueError, match="finite metres"):
        draw_free_space(img, np.array([1.0, np.nan]), 4.0)
