"""The tiny preset's state_input (measured velocity into the act token), answer_box (the referred row's box into
the answer token), history_dropout (whole TVBI histories blanked in training) and state_dropout (the measured velocity
blanked in training): each does what it says through its own input, and a missing state is a clear error."""

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

B, K, H, M = 2, 4, 4, 4


def _policy(**switches) -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **switches)).eval()


def _batch(seed: int = 0) -> dict:
    ep = episode(seed, H, B, K, n_valid=3)
    ep["slots"][-1] = torch.tensor([0, 1])  # a person referred in the current frame of both rows
    ep["valid"][-1, :, :2] = 1
    return window_batch(ep, H - 1, H, ep["slots"], M, INSTRUCTIONS)


def _waypoints(policy: RefertrackPolicy, batch: dict) -> torch.Tensor:
    with torch.no_grad():
        return policy.predict_window(batch)["waypoints"]


def test_state_input_reads_the_current_measured_velocity():
    policy, batch = _policy(state_input=True), _batch()
    moved = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    moved[schema.STATE_KEY][:, -1] += 1.0  # the current frame's velocity
    assert not torch.allclose(_waypoints(policy, batch), _waypoints(policy, moved))
    older = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    older[schema.STATE_KEY][:, :-1] += 1.0  # earlier frames of the window are not read
    torch.testing.assert_close(_waypoints(policy, batch), _waypoints(policy, older))
    off = _policy(state_input=False)
    assert not hasattr(off, "p_state")
    torch.testing.assert_close(_waypoints(off, batch), _waypoints(off, moved))


def test_state_dropout_blanks_the_velocity_in_training_only():
    batch = _batch()
    moved = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    moved[schema.STATE_KEY][:, -1] += 1.0

    def trained(policy: RefertrackPolicy, b: dict) -> torch.Tensor:
        torch.manual_seed(1)  # the same draws of every training-time augmentation for both batches
        with torch.no_grad():
            return policy.train().predict_window(b)["waypoints"]

    dropped = _policy(state_input=True, state_dropout=1.0)
    torch.testing.assert_close(trained(dropped, batch), trained(dropped, moved))  # every sample sees zeros
    kept = _policy(state_input=True, state_dropout=0.0)
    assert not torch.allclose(trained(kept, batch), trained(kept, moved))
    dropped.eval()  # inference always reads it
    assert not torch.allclose(_waypoints(dropped, batch), _waypoints(dropped, moved))
    with pytest.raises(ValueError, match="state_dropout must be in \\[0, 1\\]"):
        tiny_config(state_dropout=1.5)


def test_state_input_axes_reads_only_the_named_components():
    policy, batch = _policy(state_input=True, state_input_axes=("y.vel", "omega.vel")), _batch()
    fast = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    fast[schema.STATE_KEY][:, -1, 0] += 1.0  # forward speed: not read
    torch.testing.assert_close(_waypoints(policy, batch), _waypoints(policy, fast))
    turning = {**batch, schema.STATE_KEY: batch[schema.STATE_KEY].clone()}
    turning[schema.STATE_KEY][:, -1, 2] += 1.0  # yaw rate: read
    assert not torch.allclose(_waypoints(policy, batch), _waypoints(policy, turning))
    for bad in ((), ("x.vel", "speed")):
        with pytest.raises(ValueError, match="state_input_axes must be a non-empty subset"):
            tiny_config(state_input_axes=bad)


def test_state_input_axes_from_the_command_line_of_a_saved_config(tmp_path):
    """lerobot-train --policy.path=<ckpt> --policy.state_input_axes=[y.vel,omega.vel]: draccus hands the override of a
    loaded config over letter by letter; it still means the two names."""
    tiny_config(state_input=True).save_pretrained(tmp_path)
    for text in ("[y.vel,omega.vel]", "y.vel,omega.vel"):
        cfg = PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=[f"--state_input_axes={text}"])
        assert cfg.state_input_axes == ("y.vel", "omega.vel")
    with pytest.raises(Exception) as err:  # draccus's ParsingError, caused by our ValueError
        PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=["--state_input_axes=[x.vel,speed]"])
    assert "state_input_axes must be a non-empty subset" in str(err.value.__cause__)


def test_answer_box_carries_the_referred_rows_box():
    """The answer token = the slot word + P_bbox(that row's box) + its RoI token; <NO_EXIST> carries P_bbox(0)."""
    policy = _policy(answer_box=True)
    boxes = torch.rand(B, K, 4)
    roi = torch.randn(B, K, policy.d_model)
    slot = torch.tensor([2, K])
    with torch.no_grad():
        box = policy._chosen(boxes, slot)
        torch.testing.assert_close(box, torch.stack([boxes[0, 2], torch.zeros(4)]))
        ans = policy._answer(slot, box, roi, None)  # (B, 3, D)
        words = policy._embed_tokens(policy.slot_vocab_ids[slot])  # (B, D)
        torch.testing.assert_close(ans[0, 0], words[0] + policy.p_bbox(boxes[0, 2]) + roi[0, 2])
        torch.testing.assert_close(ans[1, 0], words[1] + policy.p_bbox(torch.zeros(4)))
        plain = _policy(answer_box=False)
        torch.testing.assert_close(
            plain._answer(slot, box, roi, None)[:, 0], plain._embed_tokens(plain.slot_vocab_ids[slot])
        )


def test_answer_box_feeds_the_chosen_box_to_the_planner():
    policy, batch = _policy(answer_box=True), _batch()
    h = torch.randn(B, policy.d_model)
    with torch.no_grad():
        box = torch.rand(B, 4)
        torch.testing.assert_close(policy._plans(h, box, None)[0][:, 0], policy.planner(h + policy.act_box(box)))
        assert not torch.allclose(
            policy._plans(h, box, None)[0][:, 0], policy._plans(h, torch.zeros(B, 4), None)[0][:, 0]
        )
        moved = {**batch, schema.CATALOG_BOXES_KEY: batch[schema.CATALOG_BOXES_KEY].clone()}
        moved[schema.CATALOG_BOXES_KEY][0, -1, 0] += 0.05  # row 0 = the referred row of sample 0
        out, out2 = policy.predict_window(batch)["waypoints"], policy.predict_window(moved)["waypoints"]
        assert not torch.allclose(out[0], out2[0])
    assert not hasattr(_policy(answer_box=False), "act_box")


def test_a_missing_state_names_the_key():
    policy, batch = _policy(state_input=True), _batch()
    batch.pop(schema.STATE_KEY)
    with pytest.raises(ValueError, match="observation.state"):
        policy.predict_window(batch)
    policy.reset()
    obs = {k: v[:, -1] for k, v in batch.items() if k.startswith("observation.") and not k.endswith("_is_pad")}
    with pytest.raises(ValueError, match="state_input=True needs 'observation.state'"):
        policy.select_action({**obs, schema.TASK_KEY: INSTRUCTIONS})


def test_a_nan_state_is_rejected():
    policy, batch = _policy(state_input=True), _batch()
    batch[schema.STATE_KEY][0, -1, 0] = float("nan")
    with pytest.raises(ValueError, match="observation.state contains NaN"):
        policy.predict_window(batch)


def test_history_dropout_blanks_whole_histories_in_training_only():
    batch = _batch()
    blank = {**batch, schema.TARGET_BOX_KEY: torch.zeros_like(batch[schema.TARGET_BOX_KEY])}
    always = _policy(history_dropout=1.0)
    with torch.no_grad():
        torch.testing.assert_close(always.train().predict_window(batch)["waypoints"], _waypoints(always.eval(), blank))
        assert not torch.allclose(_waypoints(always.eval(), batch), _waypoints(always, blank))  # eval: never
    never = _policy(history_dropout=0.0)
    with torch.no_grad():
        torch.testing.assert_close(never.train().predict_window(batch)["waypoints"], _waypoints(never.eval(), batch))


def test_history_dropout_out_of_range_names_the_field():
    with pytest.raises(ValueError, match="history_dropout must be in"):
        tiny_config(history_dropout=1.5)
