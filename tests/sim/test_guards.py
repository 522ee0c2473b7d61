"""Guards that keep the benchmark honest (slow): the oracle follows; the central-box servo, which neither reads the
instruction nor predicts anything, does not. If a change makes following trivial again (a target that stands still
in front of the robot), the servo's bound fails; if it makes the oracle's data unusable, the oracle's does.

The controllers are those of ``lerobot_refertrack/baselines``, on the first 20 episodes of the packaged val suites at
128 px, with the evaluation's default detector (``sim``)."""

import pytest

from lerobot_refertrack.sim.evaluate import run_baseline

N = 20


@pytest.mark.slow
@pytest.mark.parametrize("split, max_sr", [("STT", 50.0), ("DT", 30.0)])
def test_the_central_box_servo_does_not_track(split, max_sr):
    res, _ = run_baseline("servo", split, n_episodes=N, image_size=128, progress=False)
    assert res.sr <= max_sr, f"servo SR {res.sr:.0f} on {split}: following became trivial"


@pytest.mark.slow
@pytest.mark.parametrize("split", ["STT", "DT"])
def test_the_oracle_tracks(split):
    res, finals = run_baseline("oracle", split, n_episodes=N, image_size=128, progress=False)
    failed = [(f["seed"], f["end_reason"]) for f in finals if not f["sr"]]
    assert res.sr >= 90.0 and res.cr <= 5.0, f"oracle on {split}: SR {res.sr:.0f}, CR {res.cr:.0f}; failed {failed}"
