"""The oracle labels states that another driver produced (DAgger, executed-command noise) from what was executed."""

import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.data.episode import EpisodeJob, EpisodeRunner


class HalfSpeed:
    """Executes half of the expert's command: the robot lags the expert, as a weak policy does."""

    def reset(self, job: EpisodeJob) -> None:
        pass

    def act(self, obs: dict, instruction: str, expert_action: np.ndarray, job: EpisodeJob, step: int) -> np.ndarray:
        return (0.5 * np.asarray(expert_action)).astype(np.float32)


def _flips(vx: np.ndarray) -> int:
    """Steps where the forward label jumps by more than 0.8 m/s and straight back the next step."""
    d = np.diff(vx)
    return int(((np.abs(d[:-1]) > 0.8) & (np.abs(d[1:]) > 0.8) & (np.sign(d[:-1]) != np.sign(d[1:]))).sum())


def test_labels_of_driven_states_do_not_flip_between_full_and_zero_speed():
    runner = EpisodeRunner(64, 4, driver=HalfSpeed(), max_episode_steps=80)
    flips, steps = 0, 0
    for i in range(3):
        rec = runner.run(EpisodeJob(index=i, split="STT", env_seed=123 + i, seed=0))
        vx = rec.frames[schema.ACTION_KEY][:, 0]
        flips, steps = flips + _flips(vx), steps + len(vx)
    runner.close()
    assert steps > 100 and flips <= 2, f"{flips} full/zero flips of the forward label in {steps} steps"
