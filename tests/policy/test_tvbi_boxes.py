"""``tvbi_boxes``: the FIFO of TVBI boxes holds the referred rows (default) or the batch's ground-truth target boxes.

The default path is pinned by ``tvbi_default_actions.json``: the actions (to 1e-5, across CPUs) and slots of a seeded
tiny policy streamed over a synthetic episode, captured with the code before the switch existed
(``python tests/policy/test_tvbi_boxes.py`` rewrites it; do so only when a change to the tiny model is meant to change
its actions).
"""

import json
from pathlib import Path

import pytest
import torch
from refertrack_testlib import INSTRUCTIONS, episode, tiny_config

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy
from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig

STEPS, B, K, H, M = 6, 2, 4, 4, 4
GOLDEN = Path(__file__).with_name("tvbi_default_actions.json")


def _policy(**overrides) -> RefertrackPolicy:
    torch.manual_seed(0)
    return RefertrackPolicy(tiny_config(num_slots=K, history_len=H, num_waypoints=M, **overrides)).eval()


def _obs(ep: dict, s: int, target_box: torch.Tensor | None = None) -> dict:
    obs = {
        schema.IMAGE_KEY: ep["images"][s],  # (B, 3, h, w)
        schema.CATALOG_BOXES_KEY: ep["boxes"][s],  # (B, K, 4)
        schema.CATALOG_VALID_KEY: ep["valid"][s],  # (B, K)
        schema.TASK_KEY: INSTRUCTIONS,
    }
    if target_box is not None:
        obs[schema.TARGET_BOX_KEY] = target_box  # (B, 4)
    return obs


def _gt_boxes(ep: dict, s: int) -> torch.Tensor:
    """(B, 4) the ground-truth slot's row of step ``s`` (zeros for <NO_EXIST>), as the env's target.box holds it."""
    padded = torch.cat([ep["boxes"][s], torch.zeros(B, 1, 4)], dim=1)  # (B, K+1, 4)
    return padded[torch.arange(B), ep["slots"][s]]


def _stream(policy: RefertrackPolicy, ep: dict, with_gt: bool) -> tuple[torch.Tensor, torch.Tensor, list]:
    """Actions (S, B, 3), slots (S, B) and the memory's box FIFO (B, H-1, 4) after each step."""
    policy.reset()
    acts, slots, fifo = [], [], []
    with torch.no_grad():
        for s in range(STEPS):
            acts.append(policy.select_action(_obs(ep, s, _gt_boxes(ep, s) if with_gt else None)))
            slots.append(policy.last_output["slot"])
            fifo.append(policy.memory.boxes.clone())
    return torch.stack(acts), torch.stack(slots), fifo


def _default_run() -> tuple[torch.Tensor, torch.Tensor]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one reduction order, whatever the machine's core count
    try:
        acts, slots, _ = _stream(_policy(), episode(11, STEPS, B, K), with_gt=False)
    finally:
        torch.set_num_threads(threads)
    return acts, slots


def test_default_actions_are_those_from_before_the_switch():
    acts, slots = _default_run()
    golden = json.loads(GOLDEN.read_text())
    assert torch.equal(slots, torch.tensor(golden["slots"], dtype=slots.dtype))
    # bit-identical on the CPU that captured it; another CPU's kernels (AVX2 vs AVX-512) move the sums in the last
    # bits (7e-7 on an AMD EPYC with AVX-512), while any change of behaviour moves actions by orders of magnitude more
    torch.testing.assert_close(acts, torch.tensor(golden["actions"], dtype=acts.dtype), rtol=0.0, atol=1e-5)


def test_the_switch_is_validated_and_defaults_to_the_referred_boxes():
    assert RefertrackConfig(preset="tiny").tvbi_boxes == "referred"
    with pytest.raises(ValueError, match=r"tvbi_boxes must be one of \['referred', 'ground_truth'\], got 'oracle'"):
        tiny_config(tvbi_boxes="oracle")
    with pytest.raises(ValueError, match="tvbi_boxes='ground_truth' needs use_tvbi=True"):
        tiny_config(tvbi_boxes="ground_truth", use_tvbi=False)


def test_default_mode_ignores_a_target_box_in_the_batch():
    ep = episode(12, STEPS, B, K)
    policy = _policy()
    acts, slots, fifo = _stream(policy, ep, with_gt=False)
    acts_gt, slots_gt, fifo_gt = _stream(policy, ep, with_gt=True)
    assert torch.equal(acts, acts_gt) and torch.equal(slots, slots_gt)
    for s in range(STEPS):  # the newest FIFO entry is the referred row (zeros for <NO_EXIST>)
        padded = torch.cat([ep["boxes"][s], torch.zeros(B, 1, 4)], dim=1)
        assert torch.equal(fifo_gt[s][:, -1], padded[torch.arange(B), slots[s]])


def test_ground_truth_mode_pushes_the_target_box_and_still_refers():
    ep = episode(13, STEPS, B, K)
    policy = _policy(tvbi_boxes="ground_truth")
    _, slots, fifo = _stream(policy, ep, with_gt=True)
    for s in range(STEPS):
        assert torch.equal(fifo[s][:, -1], _gt_boxes(ep, s))  # the FIFO holds the ground truth, step by step
    assert torch.equal(fifo[-1], torch.stack([_gt_boxes(ep, s) for s in range(STEPS - H + 1, STEPS)], dim=1))
    assert policy.last_output["refer_logits"] is not None  # it still refers, with its own slot
    ref = _policy()  # same weights: the first step sees an empty history in both modes, so the slot is the same
    ref.reset()
    with torch.no_grad():
        ref.select_action(_obs(ep, 0))
    assert torch.equal(slots[0], ref.last_output["slot"])
    differs = any(not torch.equal(fifo[s][:, -1], _referred(ep, s, slots[s])) for s in range(STEPS))
    assert differs  # on this episode the referred rows and the ground truth part ways at least once


def _referred(ep: dict, s: int, slot: torch.Tensor) -> torch.Tensor:
    padded = torch.cat([ep["boxes"][s], torch.zeros(B, 1, 4)], dim=1)
    return padded[torch.arange(B), slot]


def test_ground_truth_mode_equals_the_default_when_the_ground_truth_is_what_it_refers_to():
    ep = episode(14, STEPS, B, K)
    acts, slots, _ = _stream(_policy(), ep, with_gt=False)
    gt = _policy(tvbi_boxes="ground_truth")
    gt.reset()
    acts_gt = []
    with torch.no_grad():
        for s in range(STEPS):
            acts_gt.append(gt.select_action(_obs(ep, s, _referred(ep, s, slots[s]))))
    assert torch.equal(acts, torch.stack(acts_gt))


def test_ground_truth_mode_without_the_box_says_what_is_missing():
    ep = episode(15, 1, B, K)
    policy = _policy(tvbi_boxes="ground_truth")
    policy.reset()
    with pytest.raises(ValueError, match=r"tvbi_boxes='ground_truth' needs 'observation.target.box'"):
        policy.select_action(_obs(ep, 0))
    policy.reset()
    bad = torch.full((B, 4), float("nan"))
    with pytest.raises(ValueError, match="observation.target.box"):
        policy.select_action(_obs(ep, 0, bad))
    policy.reset()
    with pytest.raises(ValueError, match=r"observation.target.box must be \(B, 4\)"):
        policy.select_action(_obs(ep, 0, torch.zeros(B, 3)))


if __name__ == "__main__":  # rewrite the golden file from the current code
    a, sl = _default_run()
    GOLDEN.write_text(json.dumps({"actions": a.tolist(), "slots": sl.tolist()}) + "\n")
    print(f"wrote {GOLDEN}")
