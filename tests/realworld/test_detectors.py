"""The detector interface: HOG on a real photograph, YOLO11 from its yaml, ByteTrack ids, the sim model, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rw_helpers import BUS_PEOPLE, bus_photo, needs_ultralytics, small_config, strong_person_yolo

from lerobot_refertrack import schema
from lerobot_refertrack.perception.catalog import build_catalog
from lerobot_refertrack.perception.detector import GroundTruth, check_detector_spec, make_detector
from lerobot_refertrack.perception.matching import DetectionCounts, greedy_matches, iou_matrix
from lerobot_refertrack.perception.tracking import ByteTrackConfig, PersonTracker
from lerobot_refertrack.policy import RefertrackPolicy, make_refertrack_pre_post_processors


def _moving_boxes(t: int) -> tuple[np.ndarray, np.ndarray]:
    """Two people walking toward each other, (2, 4) px and scores."""
    a = np.array([20 + 4 * t, 40, 60 + 4 * t, 140], float)
    b = np.array([300 - 4 * t, 50, 340 - 4 * t, 160], float)
    return np.stack([a, b]), np.array([0.9, 0.8])


def test_bytetrack_keeps_ids_on_a_synthetic_sequence():
    tr = PersonTracker(ByteTrackConfig())
    seen = []
    for t in range(12):
        boxes, ids, _ = tr.update(*_moving_boxes(t))
        order = np.argsort(boxes[:, 0])  # left person first
        seen.append(ids[order])
    confirmed = np.array(seen[2:])  # (10, 2): after confirmation
    assert (confirmed >= 0).all()
    assert (confirmed == confirmed[0]).all(), confirmed  # the same id for each person on every frame
    assert confirmed[0, 0] != confirmed[0, 1]
    tr.reset()  # a new episode: tracks forgotten
    for t in range(3):
        boxes, ids, _ = tr.update(*_moving_boxes(t))
    assert len(boxes) == 2


def test_tracker_rejects_bad_scores():
    tr = PersonTracker()
    with pytest.raises(ValueError, match="scores must be finite and in"):
        tr.update(np.array([[0, 0, 10, 20]]), np.array([1.5]))
    with pytest.raises(ValueError, match="not finite"):
        tr.update(np.array([[0, np.nan, 10, 20]]), np.array([0.5]))


@needs_ultralytics  # the photograph ships with ultralytics
def test_hog_finds_people_in_a_photograph_and_drives_one_policy_step():
    det = make_detector("hog")
    img = bus_photo()
    out = det(img)
    assert len(out.boxes_px) >= 1
    centres = (out.boxes_px[:, :2] + out.boxes_px[:, 2:]) / 2
    inside = (
        (centres[:, None, 0] >= BUS_PEOPLE[None, :, 0])
        & (centres[:, None, 0] <= BUS_PEOPLE[None, :, 2])
        & (centres[:, None, 1] >= BUS_PEOPLE[None, :, 1])
        & (centres[:, None, 1] <= BUS_PEOPLE[None, :, 3])
    ).any(1)
    assert inside.sum() >= 1, out.boxes_px  # at least one detection is on a person
    # pixels -> catalog -> one policy step, through the checkpoint's own preprocessor (detector step included)
    cfg = small_config(detector="hog")
    policy = RefertrackPolicy(cfg).eval()
    pre, post = make_refertrack_pre_post_processors(cfg)
    obs = {schema.IMAGE_KEY: torch.from_numpy(img).permute(2, 0, 1).float() / 255, "task": "Follow the man"}
    obs[schema.STATE_KEY] = torch.zeros(3)  # the base's measured velocity (the tiny preset's state_input)
    batch = pre(obs)
    assert batch[schema.CATALOG_VALID_KEY].sum() >= 1
    expected = build_catalog(out.boxes_px, (img.shape[1], img.shape[0]), cfg.num_slots)
    np.testing.assert_allclose(batch[schema.CATALOG_BOXES_KEY][0].numpy(), expected.boxes, atol=1e-6)
    action = post(policy.select_action(batch))
    assert action.shape == (1, 3) and torch.isfinite(action).all()
    assert 0 <= int(policy.last_output["slot"][0]) <= cfg.num_slots


@needs_ultralytics
def test_yolo11_from_its_yaml_runs_the_whole_path():
    from lerobot_refertrack.perception.yolo import YoloConfig, YoloPersonDetector

    torch.manual_seed(0)
    det = YoloPersonDetector(YoloConfig(weights="yolo11n.yaml", imgsz=128))  # random weights, offline
    strong_person_yolo(det)
    img = np.random.default_rng(0).integers(0, 255, (128, 160, 3), dtype=np.uint8)
    first, second = det(img), det(img)
    assert len(first.boxes_px) >= 1 and (first.scores >= 0.1).all()
    assert (second.track_ids >= 0).any()  # ByteTrack confirmed the static boxes
    assert (first.boxes_px[:, [0, 2]] <= 160).all() and (first.boxes_px[:, [1, 3]] <= 128).all()
    # the preprocessor's detector step, the catalog and one policy step on the same frame
    cfg = small_config(detector="yolo:yolo11n.yaml")
    pre, post = make_refertrack_pre_post_processors(cfg)
    step = next(s for s in pre.steps if type(s).__name__ == "RefertrackDetectorProcessorStep")
    step._detector = det  # the same (biased) network; the step's own tracker
    policy = RefertrackPolicy(cfg).eval()
    frame = torch.from_numpy(img).permute(2, 0, 1).float() / 255
    batch = pre({schema.IMAGE_KEY: frame, schema.STATE_KEY: torch.zeros(3), "task": "Follow her"})
    assert batch[schema.CATALOG_VALID_KEY].sum() >= 1
    assert torch.isfinite(post(policy.select_action(batch))).all()


@needs_ultralytics
def test_yolo_missing_weights_fail_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        make_detector(f"yolo:{tmp_path / 'yolo11x.pt'}")


def test_sim_detector_model_needs_ground_truth():
    det = make_detector("sim", image_size=128)
    det.reset()
    gt = GroundTruth(
        boxes_px=np.array([[40, 20, 70, 110]], float),
        ids=np.array([3]),
        visible_px=np.array([2000]),
        rng=np.random.default_rng(0),
    )
    out = det(None, ground_truth=gt)
    assert out.boxes_px.shape[1] == 4 and len(out.scores) == len(out.boxes_px)
    with pytest.raises(ValueError, match="cannot see pixels"):
        det(np.zeros((128, 128, 3), np.uint8))


def test_bad_detector_specs_and_frames():
    with pytest.raises(ValueError, match="unknown detector 'ssd'"):
        make_detector("ssd")
    with pytest.raises(ValueError, match="cannot see pixels"):
        check_detector_spec("sim")
    with pytest.raises(ValueError, match="uint8 RGB"):
        make_detector("hog")(np.zeros((64, 64), np.float32))


def test_matching_counts():
    gt = np.array([[0, 0, 10, 20], [50, 50, 60, 70]], float)
    pred = np.array([[1, 0, 10, 20], [100, 100, 110, 120]], float)
    assert iou_matrix(pred, gt).shape == (2, 2)
    assert greedy_matches(pred, gt, 0.5) == [(0, 0)]
    c = DetectionCounts()
    c.add(pred, gt, 0.5)
    assert (c.true_positives, c.false_positives, c.false_negatives) == (1, 1, 1)
    assert c.recall == 0.5 and c.precision == 0.5


@needs_ultralytics
def test_yolo_spec_takes_an_image_size():
    det = make_detector("yolo:yolo11n.yaml@128")
    assert det.config.weights == "yolo11n.yaml" and det.config.imgsz == 128
    with pytest.raises(ValueError, match="must be an integer"):
        make_detector("yolo:yolo11n.yaml@big")
    with pytest.raises(ValueError, match="multiple of 32"):
        make_detector("yolo:yolo11n.yaml@100")
