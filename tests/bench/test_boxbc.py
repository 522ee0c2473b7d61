"""``refertrack-bench boxbc``: a dataset's labels fitted from the referred box history, driven in closed loop."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from lerobot_refertrack import schema
from lerobot_refertrack.bench import boxbc


def _columns() -> dict[str, np.ndarray]:
    """Two episodes of K=2 rows, stored out of order, with one Refer-QA row and one frame without the target."""
    box = [[0.1, 0.2, 0.3, 0.4], [0.5, 0.5, 0.6, 0.9]]
    rows = [  # (episode, frame, slot, is_qa)
        (1, 1, 0, 0),
        (0, 0, 1, 0),
        (1, 0, 2, 0),  # slot K: no target in the catalog
        (0, 1, 0, 0),
        (2, 0, 0, 1),  # Refer-QA
    ]
    n = len(rows)
    return {
        "episode_index": np.array([r[0] for r in rows]),
        "frame_index": np.array([r[1] for r in rows]),
        schema.TARGET_SLOT_KEY: np.array([[r[2]] for r in rows], float),
        schema.SAMPLE_IS_QA_KEY: np.array([[r[3]] for r in rows], float),
        schema.CATALOG_BOXES_KEY: np.tile(np.array(box).reshape(1, 8), (n, 1)),
        schema.STATE_KEY: np.arange(n * 3, dtype=float).reshape(n, 3),
        schema.ACTION_KEY: np.arange(n * 3, dtype=float).reshape(n, 3) + 100,
    }


def test_training_rows_follow_each_episode_in_frame_order():
    cfg = boxbc.BoxBCConfig(dataset="unused", history=2)
    x, y = boxbc.training_rows(_columns(), cfg)
    assert x.shape == (4, 2 * 5 + 3)  # the Refer-QA row is skipped
    # episode 0: frame 0 (stored row 1, slot 1), then frame 1 (stored row 3, slot 0)
    assert y[:2].tolist() == [[103, 104, 105], [109, 110, 111]]
    assert x[1, :5].tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4, 1])  # newest: slot 0's box
    assert x[1, 5:10].tolist() == pytest.approx([0.5, 0.5, 0.6, 0.9, 1])  # then slot 1's
    assert x[1, 10:].tolist() == [9, 10, 11]  # its measured velocity
    # episode 1: frame 0 has no target (zeros); its history does not reach into episode 0
    assert x[2, :10].tolist() == [0] * 10
    assert x[3, 5:10].tolist() == [0] * 5 and x[3, 4] == 1
    x0, _ = boxbc.training_rows(_columns(), boxbc.BoxBCConfig(dataset="unused", history=2, state=False))
    assert x0[:, 10:].tolist() == [[0, 0, 0]] * 4


def test_a_nan_label_is_a_clear_error():
    cols = _columns()
    cols[schema.ACTION_KEY][3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        boxbc.training_rows(cols, boxbc.BoxBCConfig(dataset="unused"))


def test_a_dataset_of_questions_only_is_a_clear_error():
    cols = _columns()
    cols[schema.SAMPLE_IS_QA_KEY][:] = 1
    with pytest.raises(ValueError, match="no nav rows"):
        boxbc.training_rows(cols, boxbc.BoxBCConfig(dataset="unused"))


def test_main_fits_a_collected_dataset_and_writes_the_table(tmp_path, capsys):
    pytest.importorskip("lerobot_refertrack.sim.env")
    from lerobot_refertrack.data.collect import CollectConfig, collect

    data = tmp_path / "nav"
    cfg = CollectConfig(output=str(data), num_episodes=2, image_size=64, num_slots=4, workers=1, max_episode_steps=12)
    collect(cfg)
    out = tmp_path / "eval"
    args = ["--dataset", str(data), "--splits", "STT", "--n-episodes", "1", "--episode-length", "8"]
    boxbc.main([*args, "--fit-steps", "20", "--out", str(out)])
    fit = json.loads((out / "fit.json").read_text())
    assert 0 < fit["rows"] <= 24 and set(fit["train_mse"]) == set(schema.STATE_NAMES)
    assert "| boxbc |" in (out / "table.md").read_text()
    row = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert row["method"] == "boxbc" and row["split"] == "STT" and row["steps"] <= 8


def test_dagger_rounds_add_the_controllers_own_states_labelled_by_the_oracle(tmp_path):
    pytest.importorskip("lerobot_refertrack.sim.env")
    from lerobot_refertrack.data.collect import CollectConfig, collect

    data = tmp_path / "nav"
    collect(CollectConfig(output=str(data), num_episodes=1, image_size=64, num_slots=4, workers=1, max_episode_steps=6))
    out = tmp_path / "eval"
    args = ["--dataset", str(data), "--splits", "STT", "--n-episodes", "1", "--episode-length", "5", "--out", str(out)]
    boxbc.main([*args, "--fit-steps", "5", "--dagger-rounds", "2", "--dagger-episodes", "2", "--dagger-betas", "1,0"])
    fit = json.loads((out / "fit.json").read_text())
    assert [(d["round"], d["beta"]) for d in fit["dagger"]] == [(1, 1.0), (2, 0.0)]
    added = [d["rows_added"] for d in fit["dagger"]]
    assert all(0 < n <= 2 * 5 for n in added)  # two episodes of at most 5 steps each round
    assert fit["rows"] == fit["dataset_rows"] + sum(added)
    assert fit["dagger"][0]["rollout_sr"] >= 0 and "| boxbc |" in (out / "table.md").read_text()


def test_the_controller_drives_unless_the_draw_picks_the_expert():
    class Fixed:
        def predict(self, x):
            return np.full((len(x), 3), 7.0)

    no_target = SimpleNamespace(detections=SimpleNamespace(target_index=None))
    env = SimpleNamespace(unwrapped=SimpleNamespace(sim_state=lambda: no_target))
    runner = SimpleNamespace(env=lambda split: env)

    controller = boxbc.BoxBCController(Fixed(), boxbc.BoxBCConfig(dataset="unused", history=2))
    obs = {
        "catalog.boxes": np.zeros(8),
        "catalog.valid": np.zeros(2),
        "catalog.track_id": np.zeros(2),
        "agent_pos": np.zeros(3),
    }
    job = boxbc.EpisodeJob(index=0, split="STT", env_seed=0, seed=0)
    expert = np.array([1.0, 0.0, 0.5])
    for beta, want in ((0.0, 7.0), (1.0, 1.0)):
        driver = boxbc.BoxBCDriver(controller, runner, beta)
        driver.reset(job)
        assert driver.act(obs, "follow", expert, job, 0)[0] == want
    assert len(controller.boxes) == 1  # reset clears the box history
    with pytest.raises(ValueError, match="dagger_betas"):
        boxbc.BoxBCConfig(dataset="unused", dagger_betas=(1.5,))


@pytest.mark.parametrize(
    "args, says",
    [
        (["--dataset", "/nonexistent"], "no meta/info.json"),
        (["--dataset", ".", "--history", "0"], "history"),
        (["--dataset", ".", "--splits", "XX"], "unknown splits"),
        (["--dataset", ".", "--dagger-betas", "half"], "--dagger-betas"),
        (["--dataset", ".", "--dagger-betas", "2"], "dagger_betas"),
    ],
)
def test_bad_arguments_exit_2(args, says, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        boxbc.main([*args, "--out", str(tmp_path)])
    assert e.value.code == 2
    assert says in capsys.readouterr().err
