"""refer_centre_gain: IBVS's yaw law on the referred box is added to the command's yaw rate, wz -= gain * bearing, or
replaces it (refer_centre_mode 'replace'); forward and lateral speeds, <NO_EXIST> steps and gain 0 are unchanged; a
bad gain or mode is named."""

import math

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, STEPS, GAIN = 2, 4, 4, 4, 1.5


def _commands(gain: float, empty_step: int, mode: str = "add") -> tuple[list[torch.Tensor], list[dict]]:
    """The (B, 3) commands and outputs of a tiny policy over a random episode; at ``empty_step`` the catalog is empty
    (only <NO_EXIST> can be answered)."""
    torch.manual_seed(0)
    policy = RefertrackPolicy(
        tiny_config(num_slots=K, history_len=H, refer_centre_gain=gain, refer_centre_mode=mode)
    ).eval()
    policy.reset()
    ep, cmds, outs = episode(2, STEPS, B, K, n_valid=3), [], []
    for t in range(STEPS):
        valid = torch.zeros_like(ep["valid"][t]) if t == empty_step else ep["valid"][t]
        obs = {
            schema.IMAGE_KEY: ep["images"][t],
            schema.CATALOG_BOXES_KEY: ep["boxes"][t],
            schema.CATALOG_VALID_KEY: valid,
            schema.STATE_KEY: ep["state"][t],
            schema.TASK_KEY: INSTRUCTIONS,
        }
        cmds.append(policy.select_action(obs))
        outs.append(dict(policy.last_output))
    return cmds, outs


@pytest.mark.parametrize("mode", ["add", "replace"])
def test_the_gain_adds_the_yaw_law_on_the_referred_box_only(mode):
    plain, _ = _commands(0.0, empty_step=2)
    servo, outs = _commands(GAIN, empty_step=2, mode=mode)
    turned = 0
    for t, (p, s, out) in enumerate(zip(plain, servo, outs, strict=True)):
        torch.testing.assert_close(s[:, :2], p[:, :2])  # vx, vy untouched
        referred = out["slot"] < K
        if t == 2:
            assert not referred.any()  # the empty catalog: <NO_EXIST>, no correction
        cx = 0.5 * (out["box"][:, 0] + out["box"][:, 2])
        bearing = (cx - 0.5) * math.radians(90.0)  # the tiny config's camera: 90 degrees
        law = -GAIN * bearing + (p[:, 2] if mode == "add" else 0.0)  # (B,)
        expected = torch.where(referred, law, p[:, 2])
        torch.testing.assert_close(s[:, 2], expected)
        turned += int((referred & (bearing.abs() > 1e-3)).sum())
    assert turned > 0  # some referred box sat off the centre, so the law changed a command


@pytest.mark.parametrize("gain", [-0.5, float("nan")])
def test_a_bad_gain_is_named(gain):
    with pytest.raises(ValueError, match="refer_centre_gain must be >= 0"):
        tiny_config(refer_centre_gain=gain)
    with pytest.raises(ValueError, match="refer_centre_mode must be one of \\['add', 'replace'\\], got 'swap'"):
        tiny_config(refer_centre_mode="swap")
