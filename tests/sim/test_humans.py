"""Walking people: route following, turns in place, pauses, waiting, yielding, the gait, and the body geometry."""

import numpy as np
import pytest

from lerobot_refertrack.schema import ATTRIBUTES
from lerobot_refertrack.sim.humans import HEIGHT_M, Human, HumanConfig, body_geometry, sample_attributes


def _human(hid=0, route=((0.0, 0.0), (10.0, 0.0)), pauses=(), attrs=None):
    attrs = attrs or sample_attributes(np.random.default_rng(hid))
    geom = body_geometry(attrs, (0.9, 0.7, 0.6), (0.1, 0.1, 0.1), (0.3, 0.3, 0.3))
    return Human(hid, attrs, np.array(route), 1.0, list(pauses), hid == 0, geom, HumanConfig())


def test_walks_its_route_at_the_speed_it_is_given_with_the_gait():
    h = _human()
    angles = []
    for _ in range(10):
        h.step(0.1, 1.0)
        angles.append(h.joint_angles())
    assert h.position == pytest.approx([1.0, 0.0]) and h.status == "walking"
    assert np.abs(np.array(angles)).max() > 0.2  # the legs and arms swing
    assert h.velocity == pytest.approx([1.0, 0.0])
    h.step(0.1, 0.4)  # the speed is whatever the env draws this step
    assert h.position == pytest.approx([1.04, 0.0])


def test_pauses_waits_when_inactive_and_finishes():
    h = _human(pauses=[(0.5, 3)])
    for _ in range(6):  # the 5th step reaches the pause point, the 6th is the first paused one
        h.step(0.1, 1.0)
    assert h.position[0] == pytest.approx(0.5) and h.status == "paused"
    for _ in range(3):
        h.step(0.1, 1.0)
    s = h.s
    for _ in range(5):
        h.step(0.1, 1.0, active=False)  # a distractor far from the robot and the target stands and waits
    assert h.s == s and h.status == "waiting"
    for _ in range(200):
        h.step(0.1, 1.0)
    assert h.status == "finished" and h.finished_steps is not None and h.finished_steps > 0


def test_sharp_corners_turn_in_place_and_small_ones_do_not():
    cfg = HumanConfig()
    h = _human(route=((0.0, 0.0), (1.0, 0.0), (1.0, 2.0)))  # a 90 degree corner at (1, 0)
    for _ in range(10):
        h.step(0.1, 1.0)
    assert h.position == pytest.approx([1.0, 0.0]) and h.yaw == pytest.approx(0.0)  # stopped at the corner
    turning = 0
    while h.status != "walking" or turning == 0:
        h.step(0.1, 1.0)
        turning += h.status == "turning"
        assert h.position[0] == pytest.approx(1.0)
    steps_needed = np.ceil((90 - cfg.instant_turn_deg) / (cfg.turn_in_place_dps * 0.1))
    assert turning == steps_needed and h.yaw == pytest.approx(np.pi / 2)
    g = _human(route=((0.0, 0.0), (1.0, 0.0), (2.0, 0.3)))  # about 17 degrees: walked through at once
    for _ in range(15):
        g.step(0.1, 1.0)
        assert g.status == "walking"


def test_yields_to_someone_standing_ahead_but_not_forever():
    a, b = _human(0, route=((2.0, 0.0), (2.0, 5.0))), _human(1)
    a.status = "paused"  # a stands 2 m ahead of b's route start... put b right behind it
    b.s = 1.4
    waited = 0
    for _ in range(40):
        s0 = b.s
        b.step(0.1, 1.0, blocked=b.blocked_ahead([a, b]))
        waited += b.s == s0
    assert waited == HumanConfig().max_yield_steps
    assert b.s > 1.4  # walked on after waiting


def test_body_geometry_shows_the_attributes():
    base = {k: v[0] for k, v in ATTRIBUTES.items()}
    hidden = lambda g, n: g.parts[n].rgba[3] == 0  # noqa: E731
    g = body_geometry({**base, "headwear": "none", "bag": "none"}, (1, 1, 1), (0, 0, 0), (0.5, 0.5, 0.5))
    assert all(hidden(g, n) for n in ("cap_crown", "hat_brim", "backpack", "shoulder_bag", "skirt"))
    g = body_geometry(
        {**base, "headwear": "hat", "bag": "backpack", "bottom_kind": "skirt"}, (1, 1, 1), (0,) * 3, (0.5,) * 3
    )
    assert not any(hidden(g, n) for n in ("hat_brim", "hat_crown", "backpack", "skirt"))
    tall = body_geometry({**base, "height": "tall"}, (1, 1, 1), (0,) * 3, (0.5,) * 3)
    short = body_geometry({**base, "height": "short"}, (1, 1, 1), (0,) * 3, (0.5,) * 3)
    assert tall.parts["head"].pos[2] > short.parts["head"].pos[2] and tall.height == HEIGHT_M["tall"]
    broad = body_geometry({**base, "build": "broad"}, (1, 1, 1), (0,) * 3, (0.5,) * 3)
    assert broad.parts["torso"].size[1] > g.parts["torso"].size[1]
    with pytest.raises(ValueError, match="top_color"):
        body_geometry({**base, "top_color": "pink"}, (1, 1, 1), (0,) * 3, (0.5,) * 3)
