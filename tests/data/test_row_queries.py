"""LeRobot 0.6's delta-window reads through column views: the same rows as LeRobot's own reads, and only on 0.6."""

import pytest
import torch

from lerobot_refertrack.data import row_queries
from lerobot_refertrack.data.collect import CollectConfig, collect
from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig


@pytest.fixture(scope="module")
def nav_root(tmp_path_factory):
    pytest.importorskip("lerobot_refertrack.sim.env")
    root = tmp_path_factory.mktemp("rows") / "nav"
    cfg = CollectConfig(output=str(root), num_episodes=3, image_size=64, num_slots=4, workers=1, max_episode_steps=12)
    collect(cfg)
    return root


def _items(root, episodes, reads: dict | None, monkeypatch) -> list[dict]:
    """Every row of the dataset with the tiny policy's windows, read with ``reads`` (None: the installed ones)."""
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.dataset_reader import DatasetReader
    from lerobot.datasets.factory import resolve_delta_timestamps

    with monkeypatch.context() as m:
        for name, method in (reads or {}).items():
            m.setattr(DatasetReader, name, method)
        meta = LeRobotDatasetMetadata("local/nav", root=root)
        windows = resolve_delta_timestamps(RefertrackConfig(preset="tiny", num_slots=4, image_size=64), meta)
        ds = LeRobotDataset("local/nav", root=root, episodes=episodes, delta_timestamps=windows)
        return [ds[i] for i in range(len(ds))]


@pytest.mark.parametrize("episodes", [None, [1, 2]], ids=["all", "filtered"])
def test_rows_equal_lerobots_own_reads(nav_root, episodes, monkeypatch):
    assert row_queries.install(), "not installed on this LeRobot 0.6"
    ours = _items(nav_root, episodes, None, monkeypatch)
    theirs = _items(nav_root, episodes, row_queries.LEROBOT_READS, monkeypatch)
    assert len(ours) == len(theirs) > 8  # windows cross episode starts (padding) and, filtered, relative indices
    for a, b in zip(ours, theirs):
        assert a.keys() == b.keys()
        for key, value in a.items():
            if isinstance(value, torch.Tensor):
                assert value.shape == b[key].shape and torch.equal(value, b[key]), key
            else:
                assert value == b[key], key
    assert ours[0]["observation.catalog.boxes"].shape == (8, 16)  # the window is there: (T, 4K)


def test_other_versions_and_the_switch_keep_lerobots_reads(monkeypatch):
    import lerobot
    from lerobot.datasets.dataset_reader import DatasetReader

    row_queries.install()
    for name, method in row_queries.LEROBOT_READS.items():
        monkeypatch.setattr(DatasetReader, name, method)
    monkeypatch.setattr(lerobot, "__version__", "0.7.1")
    assert not row_queries.install()
    monkeypatch.setattr(lerobot, "__version__", "0.6.1")
    monkeypatch.setenv(row_queries.ENV_SWITCH, "lerobot")
    assert not row_queries.install()
    assert DatasetReader._query_hf_dataset is row_queries.LEROBOT_READS["_query_hf_dataset"]
    monkeypatch.setenv(row_queries.ENV_SWITCH, "column")
    with pytest.raises(ValueError, match="REFERTRACK_ROW_QUERIES must be 'columns' or 'lerobot', got 'column'"):
        row_queries.install()
