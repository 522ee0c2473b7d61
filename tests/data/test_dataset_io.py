"""dataset_io: the writers' log hygiene."""

import os

import datasets

from lerobot_refertrack.data.dataset_io import SVT_LOG_LEVEL, quiet_writer_logs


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
