"""``refertrack-bench labels``: held-out R² of the expert's labels from what the policy sees."""

import json

import numpy as np
import pytest

from lerobot_refertrack.bench import labels


def test_heldout_r2_tells_a_function_from_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 2))
    test = np.arange(600) % 5 == 0
    assert labels.heldout_r2(x, 2.0 * x[:, 0] - x[:, 1], test, fit_steps=400) > 0.9
    assert labels.heldout_r2(x, rng.normal(size=600), test, fit_steps=400) < 0.2
    with pytest.raises(ValueError, match="both sides"):
        labels.heldout_r2(x, x[:, 0], np.zeros(600, bool), fit_steps=1)


def test_box_history_is_newest_first_with_presence():
    a, b = np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4)
    h = labels.box_history([a, b], 3).reshape(3, 5)
    assert h[0].tolist() == [0, 0, 0, 0, 0]  # the newest: absent
    assert h[1].tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4, 1.0])
    assert h[2].tolist() == [0, 0, 0, 0, 0]  # before the episode


def test_main_prints_every_input_set(capsys):
    labels.main(["--splits", "STT", "--episodes", "5", "--max-steps", "25", "--fit-steps", "20"])
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 125 and 0 <= out["pursue_share"] <= 1
    for name in labels.INPUTS:
        assert f"{name} vx all" in out and f"{name} wz pursue" in out


@pytest.mark.parametrize(
    "args", [["--splits", "XX"], ["--episodes", "3"], ["--oracle-set", "nope=1"], ["--oracle-set", "feedforward"]]
)
def test_bad_arguments_exit_2(args, capsys):
    with pytest.raises(SystemExit) as e:
        labels.main(args)
    assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
