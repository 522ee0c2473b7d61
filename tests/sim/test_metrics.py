"""EVT-Bench metric functions, each alone."""

import pytest

from lerobot_refertrack.sim import metrics as M


def test_visible_px_bounds_scale_with_resolution():
    assert M.visible_px_bounds(384, 384) == pytest.approx((3000.0, 0.3 * 384 * 384))
    lo, hi = M.visible_px_bounds(128, 128)
    assert lo == pytest.approx(3000.0 / 9) and hi == pytest.approx(0.3 * 128 * 128)
    with pytest.raises(ValueError, match="positive"):
        M.visible_px_bounds(0, 128)


def test_facing_and_following():
    assert not M.is_facing(3000, 384, 384)  # the bounds are exclusive
    assert M.is_facing(3001, 384, 384)
    assert not M.is_facing(0.3 * 384 * 384, 384, 384)
    assert M.is_facing(400, 128, 128) and not M.is_facing(300, 128, 128)
    assert M.is_following(3.0, True) and not M.is_following(3.01, True) and not M.is_following(1.0, False)


def test_collision_and_lost_counter():
    assert M.is_collision(0.49) and not M.is_collision(0.5)
    c = 0
    for _ in range(21):
        c = M.update_lost_counter(c, 4.5, following=False)
    assert c == 21 and M.is_lost(c)
    assert not M.is_lost(20)
    assert M.update_lost_counter(15, 3.5, following=False) == 15  # within 4 m: no increment, no reset
    assert M.update_lost_counter(15, 2.0, following=True) == 0  # following resets


def test_route_wait_and_end_reason_order():
    assert not M.route_wait_done(None, 5)
    assert not M.route_wait_done(4, 5) and M.route_wait_done(5, 5)
    assert M.end_reason(10, collision=True, lost=True, route_done=True) == "collision"
    assert M.end_reason(10, False, True, True) == "lost"
    assert M.end_reason(10, False, False, True) == "route_end"
    assert M.end_reason(299, False, False, False) is None
    assert M.end_reason(300, False, False, False) == "max_steps"


def test_success_rules():
    assert M.is_success("route_end", 2.0, facing=True, following=True)
    assert not M.is_success("route_end", 0.9, facing=True, following=True)  # too close at the stop
    assert not M.is_success("route_end", 2.0, facing=False, following=False)
    assert M.is_success("max_steps", 2.9, facing=True, following=True)
    assert not M.is_success("max_steps", 3.5, facing=True, following=False)
    assert not M.is_success("collision", 0.3, True, True) and not M.is_success("lost", 5.0, False, False)
    with pytest.raises(ValueError, match="unknown end reason"):
        M.is_success("timeout", 2.0, True, True)


def test_tracking_rate_and_aggregate():
    assert M.tracking_rate(30, 120) == pytest.approx(0.25)
    with pytest.raises(ValueError):
        M.tracking_rate(5, 4)
    res = M.aggregate([{"sr": 1.0, "tr": 0.5, "cr": 0.0}, {"sr": 0.0, "tr": 0.25, "cr": 1.0}])
    assert (res.sr, res.tr, res.cr, res.episodes) == (50.0, 37.5, 50.0, 2)
    with pytest.raises(ValueError, match="lacks"):
        M.aggregate([{"sr": 1.0}])
    table = M.format_table({"DT": res, "STT": res})
    assert table.index("STT") < table.index("DT") and "50.0 / 37.5 / 50.0" in table
