"""``refertrack-train-detector``: renders with exact person labels (resumable), YOLO11n training, shipped weights."""

from __future__ import annotations

import numpy as np
import pytest
from rw_helpers import needs_ultralytics

from lerobot_refertrack.perception.train_detector import label_lines, main
from lerobot_refertrack.perception.yolo import EVT_WEIGHTS


def test_label_lines_normalize_and_filter():
    boxes = np.array([[32, 16, 64, 112], [0, 0, 2, 3]], float)
    lines = label_lines(boxes, np.array([500, 500]), 128, min_height_px=5, min_visible_px=20)
    assert lines == ["0 0.375000 0.500000 0.250000 0.750000"]  # the 3 px tall one is dropped


def test_render_writes_images_labels_and_resumes(tmp_path):
    data = tmp_path / "det"
    args = ["render", "--data", str(data), "--episodes", "2", "--max-steps", "8", "--stride", "4", "--image-size", "64"]
    main(args)
    images = sorted((data / "images" / "train").glob("*.png"))
    labels = sorted((data / "labels" / "train").glob("*.txt"))
    assert len(images) == len(labels) == 4  # 2 episodes x frames 0 and 4
    rows = [ln.split() for f in labels for ln in f.read_text().splitlines()]
    assert rows and all(r[0] == "0" and all(0 <= float(v) <= 1 for v in r[1:]) for r in rows)
    assert "names:" in (data / "data.yaml").read_text()
    stamp = images[0].stat().st_mtime_ns
    main(args)  # resumed: nothing is rendered again
    assert images[0].stat().st_mtime_ns == stamp


def test_bad_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["render", "--data", str(tmp_path), "--episodes", "0"])
    assert info.value.code == 2 and "--episodes" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["train", "--data", str(tmp_path / "nothing")])
    assert info.value.code == 2 and "run the render stage first" in capsys.readouterr().err


@needs_ultralytics
@pytest.mark.skipif(not EVT_WEIGHTS.is_file(), reason="the render-trained weights are not in this checkout")
def test_shipped_render_detector_finds_the_simulated_target():
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401
    from lerobot_refertrack.perception.detector import make_detector
    from lerobot_refertrack.perception.matching import greedy_matches
    from lerobot_refertrack.sim import GYM_NAMESPACE

    env = gym.make(f"{GYM_NAMESPACE}/STT", image_size=128, suite="val", render_mode=None)
    det = make_detector("yolo_evt")
    found = 0
    for seed in range(3):  # the first frame of three held-out episodes: the target stands in view
        obs, _ = env.reset(seed=seed)
        gt = env.unwrapped.detections
        out = det(obs["pixels"]["front"])
        found += len(greedy_matches(out.boxes_px, gt.boxes_px[gt.is_target], 0.5)) > 0
        det.reset()
    env.close()
    assert found >= 2
