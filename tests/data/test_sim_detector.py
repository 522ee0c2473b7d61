"""The simulator's detector model: jitter statistics, misses, false positives, ByteTrack ids, determinism."""

import numpy as np
import pytest

from lerobot_refertrack.perception.sim_detector import SimDetector, SimDetectorConfig, detect_probability

BIG = np.array([[100.0, 80.0, 160.0, 240.0]])  # 60 x 160 px, well visible
BIG_VIS = np.array([60.0 * 160.0 * 0.8])


def _quiet(**kw) -> SimDetectorConfig:
    """No false positives, every visible person detected, unless a test asks otherwise."""
    base = dict(false_positive_rate=0.0, base_detect_prob=1.0, conf_noise_std=0.0)
    base.update(kw)
    return SimDetectorConfig(**base)


def test_jitter_is_unbiased_and_scales_with_box_size():
    det = SimDetector(_quiet(center_jitter_std=0.05, size_jitter_std=0.0, minimum_consecutive_frames=1))
    rng = np.random.default_rng(0)
    small = np.array([[100.0, 100.0, 120.0, 150.0]])  # 20 x 50
    large = np.array([[100.0, 100.0, 180.0, 300.0]])  # 80 x 200
    dx_small, dx_large = [], []
    for _ in range(400):
        det.reset()
        b, _ = det(small, np.array([1]), np.array([1500.0]), rng)
        dx_small.append((b[0, 0] + b[0, 2]) / 2 - 110.0)
        det.reset()
        b, _ = det(large, np.array([1]), np.array([16000.0]), rng)
        dx_large.append((b[0, 0] + b[0, 2]) / 2 - 140.0)
    dx_small, dx_large = np.array(dx_small), np.array(dx_large)
    assert abs(dx_small.mean()) < 0.3 * dx_small.std()
    assert dx_small.std() == pytest.approx(0.05 * 20, rel=0.15)
    assert dx_large.std() == pytest.approx(0.05 * 80, rel=0.15)


def test_tiny_and_occluded_persons_are_missed():
    cfg = SimDetectorConfig()
    boxes = np.array([[0, 0, 6, 10], [0, 0, 60, 160], [0, 0, 60, 160]], dtype=float)
    vis = np.array([50.0, 60 * 160 * 0.9, 60 * 160 * 0.05])  # tiny, big and visible, big but 95% occluded
    p = detect_probability(boxes, vis, cfg)
    assert p[0] == 0.0 and p[2] == 0.0 and p[1] == pytest.approx(cfg.base_detect_prob)
    det = SimDetector(_quiet())
    rng = np.random.default_rng(1)
    seen = np.zeros(3)
    for _ in range(50):
        _, _ = det(boxes, np.array([1, 2, 3]), vis, rng)
        for s in det.last_sources:
            seen[s - 1] += 1
    assert seen.tolist() == [0, 50, 0]


def test_false_positives_are_marked_and_inside_the_image():
    det = SimDetector(SimDetectorConfig(false_positive_rate=2.0, image_width=128, image_height=96))
    rng = np.random.default_rng(2)
    fps = 0
    for _ in range(50):
        b, ids = det(np.zeros((0, 4)), np.zeros(0), np.zeros(0), rng)
        assert b.shape == (len(ids), 4)
        assert (b[:, [0, 2]] <= 128).all() and (b[:, [1, 3]] <= 96).all() and (b >= 0).all()
        assert (det.last_sources == -1).all()
        fps += len(b)
    assert 60 < fps < 140  # Poisson mean 2 per frame, a few dropped below min_confidence


def test_bytetrack_keeps_the_id_on_a_smooth_track():
    det = SimDetector(_quiet(center_jitter_std=0.01, size_jitter_std=0.01))
    rng = np.random.default_rng(3)
    ids_a, ids_b = [], []
    for t in range(40):
        gt = np.array([[50.0 + 2 * t, 80, 100 + 2 * t, 220], [300.0 - 2 * t, 90, 340 - 2 * t, 200]])
        _, tid = det(gt, np.array([11, 22]), np.array([5000.0, 3500.0]), rng)
        src = det.last_sources
        if t > 0:  # the first frame of a new track has no confirmed id (-1), as ByteTrack reports it
            ids_a.append(int(tid[src == 11][0]))
            ids_b.append(int(tid[src == 22][0]))
    assert len(set(ids_a)) == 1 and len(set(ids_b)) == 1 and ids_a[0] != ids_b[0]
    det.reset()
    det(BIG, np.array([5]), BIG_VIS, rng)
    _, tid = det(BIG, np.array([5]), BIG_VIS, rng)
    assert int(tid[0]) == min(ids_a[0], ids_b[0])  # ids restart after reset


def test_id_switches_after_a_long_gap_far_away():
    det = SimDetector(_quiet(lost_track_buffer=3))
    rng = np.random.default_rng(4)
    for _ in range(3):
        _, tid = det(BIG, np.array([1]), BIG_VIS, rng)
    first = int(tid[0])
    for _ in range(6):
        det(np.zeros((0, 4)), np.zeros(0), np.zeros(0), rng)
    moved = BIG + np.array([150.0, 0, 150.0, 0])
    for _ in range(2):
        _, tid = det(moved, np.array([1]), BIG_VIS, rng)
    assert int(tid[0]) not in (-1, first)


def test_same_seed_same_output_and_different_seed_differs():
    def run(seed):
        det = SimDetector(SimDetectorConfig(false_positive_rate=0.5))
        rng = np.random.default_rng(seed)
        out = []
        for t in range(20):
            gt = np.array([[50.0 + t, 80, 100 + t, 220], [200.0, 100, 215, 140]])
            b, i = det(gt, np.array([1, 2]), np.array([5000.0, 400.0]), rng)
            out.append((b.round(6).tolist(), i.tolist(), det.last_sources.tolist()))
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)


@pytest.mark.parametrize(
    "boxes,ids,vis,match",
    [
        (np.zeros((2, 3)), np.zeros(2), np.zeros(2), "shape"),
        (np.zeros((2, 4)), np.zeros(3), np.zeros(2), "gt_ids"),
        (np.zeros((2, 4)), np.zeros(2), np.zeros(1), "visible_px"),
        (np.zeros((1, 4)), np.zeros(1), np.array([np.nan]), "visible_px"),
        (np.array([[5.0, 0, 1, 1]]), np.zeros(1), np.ones(1), "inverted"),
    ],
)
def test_bad_input_names_the_field(boxes, ids, vis, match):
    with pytest.raises(ValueError, match=match):
        SimDetector()(boxes, ids, vis, np.random.default_rng(0))


def test_config_validation():
    with pytest.raises(ValueError, match="full_visible_px"):
        SimDetectorConfig(min_visible_px=100, full_visible_px=50)


def test_set_image_size_rescales_thresholds_and_false_positives():
    det = SimDetector(SimDetectorConfig(false_positive_rate=3.0))
    det.set_image_size(128, 128)
    assert det.config.image_width == 128 and det.config.false_positive_rate == 3.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        b, _ = det(np.zeros((0, 4)), np.zeros(0), np.zeros(0), rng)
        assert (b <= 128).all()
    box = np.array([[10.0, 10.0, 20.0, 40.0]])  # 10 x 30 px at 128: a person ~90 px tall at 384
    assert detect_probability(box, np.array([250.0]), det.config)[0] > 0.5
    assert detect_probability(box, np.array([250.0]), SimDetectorConfig())[0] < 0.2
