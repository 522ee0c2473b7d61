"""dataset_io: the writers' log hygiene and the schema checks."""

import json
import os

import datasets
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.data.dataset_io import SVT_LOG_LEVEL, num_slots_of, quiet_writer_logs, schema_mismatch
from lerobot_refertrack.data.mix import schema_of


def test_quiet_writer_logs_hides_bars_and_restores(monkeypatch):
    monkeypatch.setenv("SVT_LOG", "unset")  # recorded, so teardown restores the real value
    monkeypatch.delenv("SVT_LOG")
    datasets.enable_progress_bars()
    with quiet_writer_logs():
        assert not datasets.is_progress_bar_enabled()
        assert os.environ["SVT_LOG"] == SVT_LOG_LEVEL
    assert datasets.is_progress_bar_enabled()


def test_quiet_writer_logs_keeps_a_user_level(monkeypatch):
    monkeypatch.setenv("SVT_LOG", "4")
    datasets.disable_progress_bars()
    try:
        with quiet_writer_logs():
            assert os.environ["SVT_LOG"] == "4"
        assert not datasets.is_progress_bar_enabled()  # it was off before: it stays off
    finally:
        datasets.enable_progress_bars()


def test_schema_checks_name_the_feature_and_the_old_2d_catalog(tmp_path):
    feats = schema.dataset_features(3, 32)
    assert schema_mismatch(feats, feats) is None and num_slots_of(feats, tmp_path) == 3
    renamed = {**feats, schema.CATALOG_VALID_KEY: {**feats[schema.CATALOG_VALID_KEY], "names": ["a", "b", "c"]}}
    assert schema_mismatch(renamed, feats) == (
        "feature 'observation.catalog.valid' has names ['a', 'b', 'c'], expected ['slot0', 'slot1', 'slot2']"
    )
    old = {**feats, schema.CATALOG_BOXES_KEY: {"dtype": "float32", "shape": [3, 4], "names": None}}
    assert "has shape (3, 4), expected (12,)" in schema_mismatch(old, feats)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"features": old}))
    with pytest.raises(ValueError, match=r"stores observation.catalog.boxes as 2-D \(3, 4\) .* write it again"):
        schema_of(tmp_path)
