"""Refer-QA synthesis: composition geometry, the dataset it writes, and the errors on bad input."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data.dataset_io import staging_path
from lerobot_refertrack.data.referqa import ReferQAConfig, compose, qa_frames, write_referqa
from lerobot_refertrack.data.sources import SynthPedesSource

sys.path.insert(0, str(Path(__file__).parent))
from referqa_fixtures import COLORS, make_synth_pedes  # noqa: E402


def test_composition_has_non_overlapping_people_and_one_absent(tmp_path):
    src = SynthPedesSource(make_synth_pedes(tmp_path / "sp"))
    cfg = ReferQAConfig(num_slots=20)
    for seed in range(10):
        comp = compose(src, np.random.default_rng(seed), cfg)
        present = [q for q in comp.queries if q.slot < 20]
        absent = [q for q in comp.queries if q.slot == 20]
        assert 2 <= len(present) <= 3 and len(absent) == 1
        assert not absent[0].box.any()
        assert int(comp.valid.sum()) == len(present)
        boxes = comp.boxes[comp.valid > 0] * 384
        for a in range(len(boxes)):
            h = boxes[a, 3] - boxes[a, 1]
            assert 0.75 * 256 - 1 <= h <= 1.5 * 256 + 1
            for b in range(a + 1, len(boxes)):
                inter_w = min(boxes[a, 2], boxes[b, 2]) - max(boxes[a, 0], boxes[b, 0])
                inter_h = min(boxes[a, 3], boxes[b, 3]) - max(boxes[a, 1], boxes[b, 1])
                assert inter_w <= 0 or inter_h <= 0
        for q in present:  # the pasted pixels are the described person's colour
            x1, y1, x2, y2 = (q.box * 384).astype(int)
            number = int(q.caption.split()[-1])
            assert np.abs(comp.image[(y1 + y2) // 2, (x1 + x2) // 2].astype(int) - COLORS[number]).max() < 40
            np.testing.assert_allclose(comp.boxes[q.slot], q.box)
        assert absent[0].caption not in {q.caption for q in present}


def test_frames_follow_the_schema(tmp_path):
    src = SynthPedesSource(make_synth_pedes(tmp_path / "sp"))
    cfg = ReferQAConfig(num_slots=8, image_size=64)
    frames = qa_frames(compose(src, np.random.default_rng(0), cfg), cfg)
    feats = schema.dataset_features(8, 64)
    for f in frames:
        for key, spec in feats.items():
            assert tuple(np.shape(f[key])) == tuple(spec["shape"]), key
        assert f[schema.SAMPLE_IS_QA_KEY][0] == 1 and not f[schema.ACTION_KEY].any()
        assert (
            f[schema.TASK_KEY].startswith("Please find a person number ") and "Answer with object indexes" in f["task"]
        )


def test_writes_a_readable_lerobot_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = SynthPedesSource(make_synth_pedes(tmp_path / "sp"))
    root = tmp_path / "qa"
    cfg = ReferQAConfig(num_slots=8, image_size=64, seed=3)
    write_referqa(src, root, 3, cfg)
    ds = LeRobotDataset("local/qa", root=root)
    assert ds.meta.total_episodes == 3 and 9 <= len(ds) <= 12
    assert not staging_path(root).exists()
    slots = []
    for i in range(len(ds)):
        item = ds[i]
        assert item[schema.IMAGE_KEY].shape == (3, 64, 64)
        slot = int(item[schema.TARGET_SLOT_KEY].reshape(-1)[0])  # LeRobot returns (1,) features as 0-dim
        slots.append(slot)
        if slot < 8:
            assert item[schema.CATALOG_VALID_KEY][slot] == 1
            rows = schema.catalog_boxes_rows(item[schema.CATALOG_BOXES_KEY])  # (32,) -> (8, 4)
            np.testing.assert_allclose(rows[slot], item[schema.TARGET_BOX_KEY])
        else:
            assert not item[schema.TARGET_BOX_KEY].any()
    assert slots.count(8) == 3
    # Same schema, no --overwrite: refused. Another schema: refused, naming the root and the field.
    with pytest.raises(FileExistsError, match="overwrite"):
        write_referqa(src, root, 1, cfg)
    with pytest.raises(ValueError, match=r"another schema: feature 'observation.catalog.boxes' has shape"):
        write_referqa(src, root, 1, ReferQAConfig(num_slots=4, image_size=64))


def test_a_failure_midway_leaves_no_complete_looking_dataset(tmp_path):
    src = SynthPedesSource(make_synth_pedes(tmp_path / "sp"))
    calls = {"n": 0}
    real = src.background

    def flaky(index, rng):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk went away")
        return real(index, rng)

    src.background = flaky
    root = tmp_path / "qa"
    with pytest.raises(OSError, match="disk went away"):
        write_referqa(src, root, 3, ReferQAConfig(num_slots=8, image_size=64))
    assert not root.exists()


def test_bad_source_folders_name_the_path_or_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SynthPedesSource(tmp_path / "nope")
    root = make_synth_pedes(tmp_path / "sp")
    entries = json.loads((root / "synthpedes-dataset.json").read_text())
    (root / "synthpedes-dataset.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        SynthPedesSource(root)
    bad = [dict(e) for e in entries]
    bad[2]["captions"] = []
    (root / "synthpedes-dataset.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"entry 2 \(Part1/2.jpg\) lacks non-empty 'captions'"):
        SynthPedesSource(root)
    bad = [dict(e) for e in entries]
    bad[1]["file_path"] = "Part1/missing.jpg"
    (root / "synthpedes-dataset.json").write_text(json.dumps(bad))
    with pytest.raises(FileNotFoundError, match="missing.jpg"):
        SynthPedesSource(root)
    (root / "synthpedes-dataset.json").write_text(json.dumps(entries))
    (root / "Part1" / "0.jpg").write_bytes(b"garbage")
    src = SynthPedesSource(root)
    with pytest.raises(ValueError, match=r"0.jpg is corrupt"):
        src.person(0, np.random.default_rng(0))
    (root / "synthpedes-dataset.json").unlink()
    with pytest.raises(FileNotFoundError, match="caption file missing"):
        SynthPedesSource(root)
