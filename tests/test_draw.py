import numpy as np
import pytest

from lerobot_refertrack.perception.draw import CHOSEN_COLOUR, SLOT_COLOUR, draw_catalog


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
