"""The IBVS baseline's pieces, alone: image features, the control law, the track association, the follower."""

import numpy as np
import pytest

from lerobot_refertrack.baselines.ibvs import (
    IBVSConfig,
    IBVSFollower,
    box_features,
    first_slot,
    ibvs_command,
    iou,
    search_command,
    track_slot,
)

CFG = IBVSConfig()


def box(u: float, h: float, w: float = 0.1, v: float = 0.55) -> np.ndarray:
    return np.array([u - w / 2, v - h / 2, u + w / 2, v + h / 2])


def test_desired_height_is_the_pinhole_height_at_the_desired_distance():
    # hfov 90: f = 0.5 / tan(45 deg) = 0.5 of the frame; 1.7 m at 2 m -> 0.425 of the frame
    assert CFG.desired_height == pytest.approx(0.425)
    assert IBVSConfig(desired_distance_m=1.0).desired_height == pytest.approx(0.85)
    assert IBVSConfig(desired_distance_m=0.5).desired_height == 1.0  # clipped to the frame


def test_command_is_zero_at_the_goal_and_signed_by_the_error():
    np.testing.assert_allclose(ibvs_command(box(0.5, CFG.desired_height), CFG), [0, 0, 0], atol=1e-6)
    right = ibvs_command(box(0.8, CFG.desired_height), CFG)
    assert right[2] < 0 and abs(right[0]) < 1e-6  # target to the right: turn right (wz < 0), no translation
    assert ibvs_command(box(0.2, CFG.desired_height), CFG)[2] > 0
    far = ibvs_command(box(0.5, CFG.desired_height / 1.25), CFG)
    assert far[0] == pytest.approx(CFG.k_dist * 0.25 * CFG.desired_distance_m)  # h*/h - 1 = 0.25: 1.25x as far
    assert ibvs_command(box(0.5, 0.9), CFG)[0] < 0  # too close: back up
    assert ibvs_command(box(0.5, 0.01), CFG)[0] == pytest.approx(CFG.max_vx)  # clipped
    assert ibvs_command(box(1.0, CFG.desired_height, w=0.02), CFG)[2] == pytest.approx(-CFG.k_yaw * np.pi / 4)
    assert ibvs_command(box(0.5, 0.3), CFG)[1] == 0.0  # differential: never lateral


def test_bad_boxes_and_configs_are_refused():
    with pytest.raises(ValueError, match="finite"):
        box_features(np.array([0.1, np.nan, 0.2, 0.3]))
    with pytest.raises(ValueError, match="inverted"):
        box_features(np.array([0.3, 0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match="zero height"):
        ibvs_command(np.array([0.1, 0.2, 0.2, 0.2]))
    with pytest.raises(ValueError, match="hfov_deg"):
        IBVSConfig(hfov_deg=0)
    with pytest.raises(ValueError, match="min_vx"):
        IBVSConfig(min_vx=0.5)


def test_iou_and_first_slot():
    a = np.array([0.0, 0.0, 0.5, 0.5])
    assert iou(a, a) == pytest.approx(1.0)
    assert iou(a, np.array([0.25, 0.0, 0.75, 0.5])) == pytest.approx(1 / 3)
    boxes = np.array([[0.6, 0.1, 0.7, 0.9], [0.05, 0.0, 0.5, 0.5], [0.0, 0.0, 0.5, 0.5], [0, 0, 0, 0]])
    assert first_slot(a, boxes, np.array([1, 1, 0, 0]), 0.1) == 1  # row 2 is the best match but not valid
    assert first_slot(a, boxes, np.array([1, 0, 0, 0]), 0.1) is None


def test_track_slot_by_id_then_nearest_within_the_gate():
    boxes = np.array([[0.1, 0.2, 0.2, 0.8], [0.6, 0.2, 0.7, 0.8], [0, 0, 0, 0]])
    valid, ids = np.array([1, 1, 0]), np.array([7, 9, -1])
    last = boxes[0]
    assert track_slot(boxes, valid, ids, 9, last, 0.25) == 1  # the id wins over proximity
    assert track_slot(boxes, valid, ids, 4, last + 0.05, 0.25) == 0  # id gone: the nearest box
    assert track_slot(boxes, valid, ids, 4, np.array([0.85, 0.2, 0.95, 0.8]), 0.1) is None  # beyond the gate
    assert track_slot(boxes, valid, ids, None, None, 0.25) is None


def test_follower_keeps_the_id_when_rows_are_shuffled_and_searches_when_lost():
    f = IBVSFollower(CFG)
    tgt, other = box(0.3, 0.4), box(0.7, 0.5)
    f.reset(tgt + 0.01, np.stack([other, tgt]), np.array([1, 1]), np.array([5, 3]))
    assert f.track_id == 3
    action, slot = f.act(np.stack([tgt, other]), np.array([1, 1]), np.array([3, 5]))  # rows swapped
    assert slot == 0 and action[2] > 0  # the target sits left of centre: turn left
    seen = action.copy()
    for _ in range(CFG.coast_steps):  # the box vanished: keep the last command for coast_steps
        action, slot = f.act(np.zeros((2, 4)), np.array([0, 0]), np.array([-1, -1]))
        assert slot == 2 and np.array_equal(action, seen)
    action, slot = f.act(np.zeros((2, 4)), np.array([0, 0]), np.array([-1, -1]))
    assert slot == 2 and action[0] == 0 and action[2] == pytest.approx(CFG.search_wz)  # last seen on the left
    far = box(0.9, 0.3)  # back with a new id, far from the last box: the nearest box is taken (no gate by default)
    action, slot = f.act(np.stack([np.zeros(4), far]), np.array([0, 1]), np.array([-1, 8]))
    assert slot == 1 and f.track_id == 8 and action[2] < 0
    assert search_command(0.9, CFG)[2] == pytest.approx(-CFG.search_wz)
