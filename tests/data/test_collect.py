"""Expert collection: the split schedule, the labeled catalog, and a tiny end-to-end collection with resume."""

import json
import shutil

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data.collect import CollectConfig, collect, episode_jobs
from lerobot_refertrack.data.episode import attribute_ids, labeled_catalog


def test_jobs_follow_the_mix_and_the_seed():
    cfg = CollectConfig(num_episodes=2000, mix=(1.0, 2.0, 1.0), seed=5)
    jobs = episode_jobs(cfg)
    counts = {s: sum(j.split == s for j in jobs) for s in ("STT", "DT", "AT")}
    assert abs(counts["DT"] / 2000 - 0.5) < 0.04 and abs(counts["STT"] / 2000 - 0.25) < 0.04
    assert [j.env_seed for j in jobs[:3]] == [0, 1, 2]
    assert [j.split for j in episode_jobs(CollectConfig(num_episodes=50, seed=5))] == [j.split for j in jobs[:50]]
    assert {j.split for j in episode_jobs(CollectConfig(num_episodes=50, mix=(0, 0, 1)))} == {"AT"}
    with pytest.raises(ValueError, match="mix"):
        CollectConfig(mix=(0, 0, 0))


def test_labeled_catalog_puts_the_target_label_on_its_row():
    boxes = np.array([[0, 0, 10, 20], [50, 50, 90, 120], [5, 5, 8, 9]], dtype=float)
    tids = np.array([4, 7, -1])
    sources = np.array([11, 22, -1])  # the last one is a false positive
    cat, slot = labeled_catalog(boxes, tids, sources, 22, (128, 128), 6, np.random.default_rng(0))
    assert cat.valid.sum() == 3 and cat.track_id[slot] == 7
    np.testing.assert_allclose(cat.boxes[slot], np.array([50, 50, 90, 120]) / 128, rtol=1e-6)
    cat2, slot2 = labeled_catalog(boxes, tids, sources, 22, (128, 128), 6, np.random.default_rng(0))
    assert slot2 == slot and np.array_equal(cat2.boxes, cat.boxes)
    _, missing = labeled_catalog(boxes, tids, sources, 33, (128, 128), 6, np.random.default_rng(0))
    assert missing == 6  # <NO_EXIST>
    _, cut = labeled_catalog(boxes, tids, sources, 11, (128, 128), 1, np.random.default_rng(0))
    assert cut == 1  # the target's box is not among the top-1 by area


def test_attribute_ids():
    ids = attribute_ids({"top_color": "red", "bag": "backpack", "height": "nonsense"})
    assert ids[schema.ATTRIBUTE_NAMES.index("top_color")] == schema.ATTRIBUTES["top_color"].index("red")
    assert ids[schema.ATTRIBUTE_NAMES.index("height")] == -1


def _read(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/nav", root=root)
    cols = ds.hf_dataset.with_format("numpy")
    keys = (schema.ACTION_KEY, schema.TARGET_SLOT_KEY, schema.CATALOG_BOXES_KEY, schema.FREE_SPACE_KEY)
    return ds, {k: np.asarray(cols[k]) for k in keys}


def test_collect_writes_resumes_and_is_deterministic(tmp_path):
    pytest.importorskip("lerobot_refertrack.sim.env")
    kw = dict(num_episodes=3, image_size=64, num_slots=8, chunk_episodes=2, max_episode_steps=25, seed=1)
    a = tmp_path / "a"
    totals = collect(CollectConfig(output=str(a), workers=1, **kw))
    assert totals["episodes"] == 3 and totals["kept"] + totals["failed"] == 3 and totals["kept"] >= 2
    ds, cols = _read(a)
    assert ds.meta.total_episodes == totals["kept"] and len(ds) == totals["samples"]
    item = ds[3]
    assert item[schema.IMAGE_KEY].shape == (3, 64, 64) and float(item[schema.SAMPLE_IS_QA_KEY]) == 0.0
    assert item["task"] and item[schema.CATALOG_BOXES_KEY].shape == (32,)  # flat: 8 slots x 4
    slots = cols[schema.TARGET_SLOT_KEY].reshape(-1)
    assert ((slots >= 0) & (slots <= 8)).all() and (slots < 8).mean() > 0.5
    free = cols[schema.FREE_SPACE_KEY]  # (N, F) metres, every nav row known
    assert free.shape == (len(ds), schema.FREE_SPACE_COLUMNS) and (free >= 0).all()
    assert (free <= schema.FREE_SPACE_RANGE_M).all() and free.std() > 0.1
    # Interrupt: the last chunk lost its marker and its dataset, a staging folder is left behind; the output is gone.
    parts = a.parent / "a.parts"
    (parts / "chunk_00001.json").unlink()
    shutil.rmtree(parts / "kept_00001", ignore_errors=True)
    (parts / ".kept_00001.partial").mkdir()
    shutil.rmtree(a)
    collect(CollectConfig(output=str(a), workers=1, **kw))
    _, again = _read(a)
    for k in cols:
        np.testing.assert_array_equal(again[k], cols[k])
    with pytest.raises(FileExistsError, match="overwrite"):
        collect(CollectConfig(output=str(a), workers=1, **kw))
    with pytest.raises(ValueError, match="other settings"):
        collect(CollectConfig(output=str(a), workers=1, overwrite=True, **{**kw, "seed": 2}))
    with pytest.raises(ValueError, match="another schema"):
        collect(CollectConfig(output=str(a), workers=1, overwrite=True, **{**kw, "num_slots": 4}))
    summary = json.loads((a / "meta" / "collect_summary.json").read_text())
    assert summary["kept"] == totals["kept"]
    # one outcome per episode, by the merged dataset's episode_index (the lengths line up)
    outcomes = json.loads((a / "meta" / "collect_episodes.json").read_text())
    assert [o["episode_index"] for o in outcomes] == list(range(ds.meta.total_episodes))
    assert [o["length"] for o in outcomes] == np.asarray(ds.meta.episodes["length"]).tolist()
    assert all(o["sr"] == 1 and 0.0 <= o["tr"] <= 1.0 and o["split"] in ("STT", "DT", "AT") for o in outcomes)
    assert [o["env_seed"] for o in outcomes] == sorted(o["env_seed"] for o in outcomes)


@pytest.mark.slow
def test_two_workers_give_the_same_dataset(tmp_path):
    pytest.importorskip("lerobot_refertrack.sim.env")
    kw = dict(num_episodes=3, image_size=64, num_slots=8, chunk_episodes=2, max_episode_steps=25, seed=1)
    collect(CollectConfig(output=str(tmp_path / "one"), workers=1, **kw))
    collect(CollectConfig(output=str(tmp_path / "two"), workers=2, **kw))
    _, one = _read(tmp_path / "one")
    _, two = _read(tmp_path / "two")
    for k in one:
        np.testing.assert_array_equal(one[k], two[k])
