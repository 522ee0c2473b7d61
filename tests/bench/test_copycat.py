"""refertrack-bench copycat: the gain of a command on its own measured-velocity input, in closed loop."""

import sys
from pathlib import Path

import pytest

from lerobot_refertrack.bench import copycat

sys.path.insert(0, str(Path(__file__).parent.parent))
from tiny_checkpoint import write_tiny_checkpoint  # noqa: E402


def _probe(path: Path) -> dict:
    cfg = copycat.CopycatConfig(str(path), "STT", (0,), offset=-0.5, axes=("x.vel",), image_size=64, max_steps=12)
    return copycat.run(cfg)[0]


def test_gain_is_zero_exactly_when_the_axis_is_not_read(tmp_path):
    blind = _probe(write_tiny_checkpoint(tmp_path / "blind", state_input=True, state_input_axes=("y.vel", "omega.vel")))
    assert blind["axis"] == "x.vel" and blind["steps"] == 12 and blind["referred"] > 0
    assert blind["gain"] == 0.0
    reads = _probe(write_tiny_checkpoint(tmp_path / "reads", state_input=True))
    assert reads["referred"] > 0 and reads["gain"] != 0.0


def test_bad_arguments_are_one_line_errors(capsys):
    for argv, msg in (
        (["--policy-path", "x", "--offset", "0"], "offset must be a finite non-zero number"),
        (["--policy-path", "x", "--axes", "speed"], "axes must be a non-empty subset"),
        (["--policy-path", "x", "--episodes", "a,b"], "--episodes must be comma-separated integers"),
    ):
        with pytest.raises(SystemExit) as err:
            copycat.main(argv)
        assert err.value.code == 2 and msg in capsys.readouterr().err
