"""The oracle on hand-made states (goal, backup, walls) and on a short simulated episode."""

from dataclasses import replace

import numpy as np
import pytest

from lerobot_refertrack.expert.oracle import OracleConfig, OracleExpert

state_mod = pytest.importorskip("lerobot_refertrack.sim.state")


def make_state(robot_xy, robot_yaw, target_xy, target_yaw=0.0, walking=False, wall_x=None):
    occ = np.zeros((60, 60), bool)  # 6 x 6 m at 0.1 m
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    if wall_x is not None:
        occ[15:45, int(wall_x / 0.1)] = True  # a wall with 1.4 m gaps near both ends
    grid = state_mod.OccupancyGrid(occupied=occ, resolution=0.1, origin=np.zeros(2))
    vel = np.array([0.8 * np.cos(target_yaw), 0.8 * np.sin(target_yaw)]) if walking else np.zeros(2)
    target = state_mod.HumanState(
        id=0,
        position=np.asarray(target_xy, float),
        yaw=target_yaw,
        velocity=vel,
        is_target=True,
        status="walking" if walking else "paused",
        # 10 m of route still ahead (a one-point route is a target at its route end)
        remaining_route=np.asarray([target_xy, np.add(target_xy, [10 * np.cos(target_yaw), 10 * np.sin(target_yaw)])]),
        attributes={},
        radius=0.25,
        max_speed=1.2 if walking else 0.0,
    )
    det = state_mod.Detections(
        np.zeros((0, 4), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), (64, 64)
    )
    return state_mod.SimState(
        dt=0.1,
        step=0,
        robot=state_mod.RobotState(np.asarray(robot_xy, float), robot_yaw, np.zeros(3), np.zeros(3)),
        limits=state_mod.RobotLimits(np.array([1.5, 0.5, 1.5]), -0.5, np.array([2.0, 2.0, 4.0])),
        robot_radius=0.25,
        humans=(target,),
        grid=grid,
        detections=det,
        split="STT",
        instruction="follow",
    )


def test_backs_up_when_the_target_is_too_close():
    ex = OracleExpert(STILL)
    for _ in range(5):
        cmd = ex.act(make_state([2.0, 3.0], 0.0, [2.5, 3.0]))
    assert ex.last_info["mode"] == "backup" and cmd[0] < 0


STILL = OracleConfig(stuck_steps=10**6, block_slip=np.inf)  # a hand-made state never moves: no wall recovery


def test_drives_towards_a_far_target_and_faces_it():
    ex = OracleExpert(STILL)
    for _ in range(5):
        cmd = ex.act(make_state([1.0, 3.0], 0.5, [4.5, 3.0]))
    assert ex.last_info["mode"] == "path" and cmd[0] > 0.3 and cmd[2] < 0  # forward, turning right to face it
    assert cmd[1] == 0.0  # differential: no sideways command


def test_pursues_a_target_in_view_and_backs_up_when_it_walks_at_the_robot():
    ex = OracleExpert(STILL)
    for _ in range(5):
        cmd = ex.act(make_state([1.0, 3.0], 0.0, [3.0, 3.0]))
    assert ex.last_info["mode"] == "pursue" and cmd[0] > 0.2 and cmd[1] == 0.0
    ex.reset()
    state = make_state([1.0, 3.0], 0.0, [2.3, 3.0], target_yaw=np.pi, walking=True)  # walks at the robot
    state = replace(
        state, humans=(replace(state.target, remaining_route=np.array([[2.3, 3.0], [0.5, 3.0], [0.5, 9.0]])),)
    )
    for _ in range(12):
        cmd = ex.act(state)
    assert ex.last_info["mode"] == "backup" and cmd[0] < -0.4  # reversing, beyond the old -0.5 m/s limit soon


def test_goal_moves_around_a_wall_that_hides_the_target():
    ex = OracleExpert(OracleConfig())
    s = make_state([1.5, 3.0], 0.0, [3.5, 3.0], wall_x=2.5)
    ex.act(s)
    goal = ex.last_info["goal"]
    assert goal[0] > 2.5  # the point before the target on the path through a gap, not the hidden spot behind the wall
    path = ex.plan_to_target(s)
    path_cells = s.grid.world_to_cell(path)
    assert not s.grid.occupied[path_cells[:, 0], path_cells[:, 1]].any()


def test_with_memory_the_hidden_target_is_sought_where_it_was_last_seen():
    seen = make_state([1.0, 1.0], 0.0, [3.0, 1.0], target_yaw=np.pi / 2, walking=True, wall_x=2.5)
    in_frame = state_mod.Detections(
        np.array([[20, 10, 30, 50]], np.float32), np.array([0]), np.array([300]), np.array([True]), (64, 64)
    )
    seen = replace(seen, detections=in_frame)
    hidden = make_state([1.0, 1.0], 0.0, [3.5, 3.0], target_yaw=np.pi / 2, walking=True, wall_x=2.5)  # past the wall
    ex = OracleExpert(replace(STILL, memory_s=0.5))
    ex.act(seen)
    ex.act(hidden)
    assert ex.last_info["mode"] == "path"
    assert ex.last_info["goal"][0] < 2.5 and ex.last_info["goal"][1] < 1.5  # short of the last sighting, not the map's
    for _ in range(5):  # memory_s runs out: the map's target again, round the wall
        ex.act(hidden)
    assert ex.last_info["goal"][0] > 2.5
    ex = OracleExpert(STILL)  # memory off: the map's target at once
    ex.act(seen)
    ex.act(hidden)
    assert ex.last_info["goal"][0] > 2.5
    ex = OracleExpert(replace(STILL, memory_s=-1.0, memory_velocity=0.0))  # never the map's target while hidden
    ex.act(seen)
    for _ in range(30):
        ex.act(hidden)
    assert ex.last_info["goal"][0] < 2.5
    with pytest.raises(ValueError, match="memory_velocity"):
        OracleConfig(memory_velocity=-1.0)


def test_the_planner_knows_only_the_walls_its_map_setting_gives():
    facing = make_state([1.5, 3.0], 0.0, [3.5, 3.0], wall_x=2.5)  # the wall ahead, in view
    away = make_state([1.5, 3.0], np.pi, [3.5, 3.0], wall_x=2.5)  # the camera turned from it

    def crosses_wall(path):  # the straight way at y = 3 through the wall, not round it through a gap
        return bool((np.abs(path[:, 1] - 3.0) < 0.3).all())

    path = OracleExpert(OracleConfig(known_map="none")).plan_to_target(facing)
    assert crosses_wall(path) and np.allclose(path[[0, -1]], [[1.5, 3.0], [3.5, 3.0]])
    assert not crosses_wall(OracleExpert(OracleConfig()).plan_to_target(away))  # the full map
    for seen_s, remembers in ((-1.0, True), (0.0, False), (0.1, True)):
        ex = OracleExpert(OracleConfig(known_map="seen", seen_s=seen_s))
        ex.reveal(away)
        assert crosses_wall(ex.plan_to_target(away))  # never shown: taken as free
        ex.reveal(facing)
        assert not crosses_wall(ex.plan_to_target(facing))
        ex.reveal(away)  # the whole episode and the last 0.1 s (2 frames) keep the wall, the current frame alone not
        assert crosses_wall(ex.plan_to_target(away)) != remembers
        if seen_s > 0:
            ex.reveal(away)  # two frames later the wall is forgotten too
            assert crosses_wall(ex.plan_to_target(away))
    with pytest.raises(ValueError, match="known_map"):
        OracleConfig(known_map="partial")


def test_predicted_positions_walk_the_remaining_route_at_top_speed():
    from lerobot_refertrack.expert.oracle import predict_positions

    s = make_state([1.0, 1.0], 0.0, [2.0, 3.0], walking=True)
    tgt = replace(s.target, remaining_route=np.array([[2.0, 3.0], [3.0, 3.0], [3.0, 5.0]]))
    future = predict_positions(tgt, 2.0, 0.1)  # 1.2 m/s for 2 s: 1 m east then 1.4 m north
    assert future.shape == (21, 2)
    np.testing.assert_allclose(future[0], [2.0, 3.0])
    np.testing.assert_allclose(future[-1], [3.0, 4.4], atol=1e-9)
    still = predict_positions(replace(tgt, status="finished"), 1.0, 0.1)
    assert np.allclose(still, [2.0, 3.0])


def test_follows_a_simulated_episode():
    pytest.importorskip("lerobot_refertrack.sim.env")
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401

    env = gym.make("gym_evt_track/STT", image_size=64, render_mode=None)
    ex = OracleExpert()
    env.reset(seed=3)
    dists = []
    for _ in range(120):
        _, _, term, trunc, info = env.step(ex.act(env.unwrapped.sim_state()))
        dists.append(info["distance"])
        assert not info["collision"]
        if term or trunc:
            break
    assert min(dists) > 0.5 and np.mean(dists[-30:]) < 2.0
    env.close()


def test_block_discs_matches_a_full_grid_check():
    from lerobot_refertrack.expert.oracle import block_discs

    grid = state_mod.OccupancyGrid(occupied=np.zeros((30, 40), bool), resolution=0.1, origin=np.array([1.0, -1.0]))
    centres, radii = [np.array([2.0, 0.5]), np.array([1.05, -0.95]), np.array([9.0, 9.0])], [0.35, 0.2, 0.5]
    out = block_discs(grid.occupied, grid, centres, radii)
    rr, cc = np.mgrid[0:30, 0:40]
    xy = grid.cell_to_world(np.stack([rr, cc], axis=-1))
    want = np.zeros((30, 40), bool)
    for c, r in zip(centres, radii):
        want |= np.hypot(xy[..., 0] - c[0], xy[..., 1] - c[1]) <= r
    assert np.array_equal(out, want) and want.sum() > 10


def _finished(state, visible_px):
    """``state`` with its target standing at its route end, shown with ``visible_px`` pixels in a 64x64 frame."""
    tgt = replace(
        state.target,
        status="finished",
        velocity=np.zeros(2),
        max_speed=1.2,
        remaining_route=state.target.position[None],
    )
    det = state_mod.Detections(
        np.array([[20, 10, 30, 50]], np.float32),
        np.array([0], np.int64),
        np.array([visible_px], np.int64),
        np.array([True]),
        (64, 64),
    )
    return replace(state, humans=(tgt,), detections=det)


def test_holds_where_it_sees_the_target_at_its_route_end():
    ex = OracleExpert(STILL)
    s = _finished(make_state([1.0, 3.0], 0.0, [2.7, 3.0]), visible_px=400)  # 1.7 m, well over the facing bound
    for _ in range(3):
        cmd = ex.act(s)
    assert ex.last_info["mode"] == "end_hold" and cmd[0] == 0.0  # not closing to the 1.2 m follow distance
    farther = _finished(make_state([1.0, 3.0], 0.0, [3.15, 3.0]), visible_px=100)  # 2.15 m, 1.2x the facing bound
    ex.act(farther)
    assert ex.last_info["mode"] == "end_hold"  # holding: it holds on while the pixels show the target
    c = ex.config
    assert c.end_max < 2.15 < min(c.end_keep_max, c.end_hold_reach + c.end_keep_slack)  # not yet holding: no hold
    ex.reset()
    hidden = _finished(make_state([1.0, 3.0], 0.0, [2.7, 3.0]), visible_px=10)  # barely in the frame
    ex.act(hidden)
    assert ex.last_info["mode"] == "pursue"  # in line of sight: the pursuit (at the end distance) goes on


def test_goes_to_a_spot_that_sees_the_route_end_past_a_wall():
    ex = OracleExpert(STILL)
    s = _finished(make_state([1.5, 3.0], 0.0, [3.5, 3.0], wall_x=2.5), visible_px=0)
    ex.act(s)
    assert ex.last_info["mode"] == "end_go"
    spot = ex.last_info["goal"]
    end = s.target.position
    assert 1.4 <= np.hypot(*(spot - end)) <= 2.2 and spot[0] > 2.5  # on the target's side of the wall
    assert ex._sees(s, spot, end, ex.config.end_view_halfwidth)


def test_end_phase_starts_within_end_range_of_the_route_end():
    ex = OracleExpert()
    s = make_state([1.0, 3.0], 0.0, [2.0, 3.0], walking=True)
    far = replace(s.target, remaining_route=np.array([[2.0, 3.0], [5.0, 3.0]]))  # 3 m left
    near = replace(s.target, remaining_route=np.array([[2.0, 3.0], [4.0, 3.0]]))  # 2 m left
    assert not ex.in_end_phase(replace(s, humans=(far,)))
    assert ex.in_end_phase(replace(s, humans=(near,)))
    assert not OracleExpert(OracleConfig(end_range=-1.0)).in_end_phase(replace(s, humans=(near,)))


def test_never_drives_at_the_target_faster_than_it_can_stop():
    s = make_state([1.0, 3.0], 0.0, [3.0, 3.0])  # 2 m ahead, standing, in view: the pursuit wants 1.2 m/s
    free = OracleExpert(replace(STILL, stop_distance=0.0))
    free.act(s)
    capped = OracleExpert(replace(STILL, stop_distance=1.9))  # stop 1.9 m short at 4 m/s^2: at most 0.89 m/s now
    capped.act(s)
    cap = np.sqrt(2 * capped.config.stop_decel * (2.0 - 1.9))
    assert free.last_info["v_to_target"] > cap + 0.1
    assert capped.last_info["v_to_target"] == pytest.approx(cap)


def test_plans_past_people_who_close_every_way():
    s = make_state([1.5, 3.0], 0.0, [3.5, 3.0], wall_x=2.5)  # the wall's gaps: y < 1.5 and y > 4.5
    people = tuple(
        replace(s.target, id=i, is_target=False, position=np.array(xy), status="paused", velocity=np.zeros(2))
        for i, xy in ((1, [2.5, 0.8]), (2, [2.5, 5.2]))  # one in each gap
    )
    s = replace(s, humans=(s.target, *people))
    path = OracleExpert().plan_to_target(s)
    cells = s.grid.world_to_cell(path)
    assert not s.grid.occupied[cells[:, 0], cells[:, 1]].any()  # through a gap, not the straight line through the wall
    assert np.hypot(*(path[-1] - s.target.position)) < 1e-9


def test_near_the_route_end_the_pixels_let_it_pursue_past_a_person_on_the_line():
    s = _finished(make_state([0.5, 3.0], 0.0, [3.3, 3.0]), visible_px=100)  # 2.8 m, 1.2x the facing bound
    person = replace(s.target, id=1, is_target=False, position=np.array([3.0, 3.05]), status="paused")
    s = replace(s, humans=(s.target, person))  # on the grid's line of sight, 1.5 m past where the pursuit stops
    ex = OracleExpert(STILL)
    assert not ex._sees(s, s.robot.position)
    ex.act(s)
    assert ex.last_info["mode"] == "pursue"  # the camera shows it: the pursuit goes on
    blind = OracleExpert(replace(STILL, end_pursue_px=-1.0))
    blind.act(s)
    assert blind.last_info["mode"] != "pursue"


def test_no_pixel_hold_where_the_target_walks_its_last_metres_at_the_robot():
    s = _finished(make_state([1.0, 3.0], 0.0, [2.7, 3.0]), visible_px=400)  # 1.7 m, well over the facing bound
    coming = replace(
        s.target, status="walking", velocity=np.array([-0.8, 0.0]), remaining_route=np.array([[2.7, 3.0], [2.2, 3.0]])
    )
    s = replace(s, humans=(coming,))  # its route ends 1.2 m from the robot (the end point closer than end_near_min)
    ex = OracleExpert(STILL)
    ex.act(s)
    assert ex.last_info["mode"] != "end_hold"
    old = OracleExpert(replace(STILL, end_near_min=0.0))
    old.act(s)
    assert old.last_info["mode"] == "end_hold"


def test_the_chased_point_is_never_at_the_robots_feet():
    ex = OracleExpert()
    p = np.array([2.0, 3.0])
    # a grid path leaving a margin: two cells beside the robot that bend every way, then straight on west
    head = np.array([p, [1.95, 3.05], [1.9, 2.98], [1.85, 3.02]])
    path = np.concatenate([head, np.stack([np.linspace(1.75, 0.5, 13), np.full(13, 3.0)], axis=1)])
    chase, _, n_chase, _ = ex._chase_point(path, 0, p)
    assert n_chase >= ex.config.chase_min and chase[0] < p[0]
    _, _, n_old, _ = OracleExpert(OracleConfig(chase_min=0.0))._chase_point(path, 0, p)
    assert n_old < ex.config.chase_min  # the bend right beside the robot was chased before


def test_backing_up_never_drives_towards_the_target():
    # DT val episode 20 (commit 978c4a7): backing up while on its way to an end spot, turned away from the target, the
    # robot drove its heading's share of the wanted velocity towards the target (0.91 m -> 0.63 m, steps 207-213).
    # Since backing up may strafe, the check is on the wanted world velocity; DT 2 backs up 51 steps today.
    pytest.importorskip("lerobot_refertrack.sim.env")
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401

    env = gym.make("gym_evt_track/DT", image_size=128, suite="val", render_mode=None)
    ex = OracleExpert()
    env.reset(seed=2)
    backups, done = 0, False
    while not done:
        s = env.unwrapped.sim_state()
        cmd = ex.act(s)
        if ex.last_info["mode"] == "backup":
            backups += 1
            to = (s.target.position - s.robot.position) / max(ex.last_info["distance"], 1e-9)
            # the wanted velocity, in the world (the smoothing then brakes to it within the acceleration limit)
            c, sn, fwd, lat = np.cos(s.robot.yaw), np.sin(s.robot.yaw), ex.last_info["forward"], ex.last_info["lateral"]
            assert (c * fwd - sn * lat) * to[0] + (sn * fwd + c * lat) * to[1] <= 1e-9
        _, _, term, trunc, info = env.step(cmd)
        done = term or trunc
    env.close()
    assert backups > 5 and info["sr"] == 1.0


def _walking_to(state, end_xy, speed=0.8):
    """``state`` with its target walking straight to ``end_xy``, its route's end."""
    here = state.target.position
    u = (np.asarray(end_xy) - here) / np.hypot(*(np.asarray(end_xy) - here))
    tgt = replace(
        state.target, status="walking", velocity=speed * u, max_speed=1.2, remaining_route=np.array([here, end_xy])
    )
    return replace(state, humans=(tgt,))


def _with_person(state, xy):
    person = replace(state.target, id=1, is_target=False, position=np.asarray(xy, float), status="paused")
    return replace(state, humans=(state.target, person))


def test_no_pixel_hold_where_the_target_walks_its_last_metres_away():
    # DT val 5, 43, 81: held while the target walked its last 2 m away, then shown below the facing bound
    s = _walking_to(_finished(make_state([1.0, 3.0], 0.0, [2.7, 3.0]), visible_px=400), [4.7, 3.0])
    ex = OracleExpert(STILL)
    ex.act(s)
    assert ex.last_info["mode"] == "pursue"  # its route ends 3.7 m away: it follows on
    old = OracleExpert(replace(STILL, end_hold_reach=-1.0))
    old.act(s)
    assert old.last_info["mode"] == "end_hold"


def test_a_target_shown_small_near_its_route_end_is_pursued_closer():
    s = _finished(make_state([1.0, 3.0], 0.0, [3.2, 3.0]), visible_px=60)  # 2.2 m, 0.65x the facing bound
    near = OracleExpert(STILL)
    near.act(s)
    fixed = OracleExpert(replace(STILL, end_follow_px=-1.0))
    fixed.act(s)
    assert near.last_info["mode"] == fixed.last_info["mode"] == "pursue"
    gap = lambda ex: float(np.hypot(*(ex.last_info["goal"] - s.target.position)))  # noqa: E731
    assert gap(fixed) == pytest.approx(fixed.config.end_follow)
    assert near.config.follow_distance <= gap(near) < gap(fixed) - 0.2


def test_near_the_route_end_a_shown_target_is_pursued_without_a_free_straight_line():
    s = _finished(make_state([1.0, 3.0], 0.0, [2.7, 3.0]), visible_px=200)  # 1.7 m, 2.2x the facing bound
    no_hold = replace(STILL, end_keep_px=99.0)
    for cfg, want in ((no_hold, True), (replace(no_hold, end_pursue_near=-9.0), False)):
        ex = OracleExpert(cfg)
        ex._straight_free = lambda *a, **k: False  # a wall beside the robot fails the straight-line test
        ex.act(s)
        assert (ex.last_info["mode"] == "pursue") is want


def test_the_pixels_count_as_in_view_away_from_the_route_end_too():
    s = make_state([1.0, 3.0], 0.0, [3.0, 3.0], walking=True)
    occ = s.grid.occupied.copy()
    occ[31, 26] = True  # a wall's end 0.1 m beside the line, 0.4 m before the target: the thickened walls hide it
    s = replace(s, grid=replace(s.grid, occupied=occ), detections=_finished(s, visible_px=200).detections)
    ex = OracleExpert(STILL)
    assert not ex.in_end_phase(s) and not ex._sees(s, s.robot.position)
    ex.act(s)
    assert ex.last_info["mode"] == "pursue"
    blind = OracleExpert(replace(STILL, pursue_px_anywhere=False))
    blind.act(s)
    assert blind.last_info["mode"] != "pursue"


def test_once_the_target_has_arrived_the_pixel_pursuit_needs_it_shown():
    s = _with_person(_finished(make_state([1.0, 3.0], 0.0, [2.45, 3.0]), visible_px=200), [1.7, 3.02])
    dim = replace(s, detections=_finished(s, visible_px=60).detections)  # 0.65x: above the keep bound of 0.5
    for cfg, want in ((STILL, False), (replace(STILL, arrived_no_keep=False), True)):
        ex = OracleExpert(replace(cfg, end_keep_px=99.0, end_holonomic=False))
        ex.act(s)
        assert ex.last_info["mode"] == "pursue"
        ex.act(dim)
        assert (ex.last_info["mode"] == "pursue") is want


def test_near_the_route_end_it_steps_aside_from_a_person_who_hides_the_target():
    s = _with_person(_finished(make_state([1.0, 3.0], 0.0, [3.0, 3.0]), visible_px=20), [2.0, 3.1])
    ex = OracleExpert(STILL)
    cmd = ex.act(s)
    assert ex.last_info["mode"] == "sidestep" and cmd[1] < -0.05  # the person stands left of the line: to the right
    ex.act(replace(s, detections=_finished(s, visible_px=120).detections))  # 1.4x: below sidestep_until_px
    assert ex.last_info["mode"] == "sidestep"
    diff = OracleExpert(replace(STILL, end_holonomic=False))
    cmd = diff.act(s)
    assert diff.last_info["mode"] != "sidestep" and cmd[1] == 0.0


def test_backing_up_it_escapes_along_a_free_direction_when_a_wall_is_behind():
    s = make_state([0.7, 3.0], 0.0, [1.5, 3.0], target_yaw=np.pi, walking=True)  # the border wall 0.6 m behind
    ex = OracleExpert(STILL)
    u_away = np.array([-1.0, 0.0])
    d = ex._escape(s, s.robot.position, u_away)
    assert abs(d[1]) > 0.4 and d @ u_away > 0  # turned away from the wall, still away from the target
    assert ex._straight_free(s, s.robot.position, s.robot.position + ex.config.escape_probe * d)
    cmd = ex.act(s)
    assert ex.last_info["mode"] == "backup" and cmd[1] != 0.0
    cmd = OracleExpert(replace(STILL, backup_holonomic=False)).act(s)
    assert cmd[1] == 0.0


def test_a_target_predicted_close_but_standing_far_does_not_stop_the_approach():
    s = make_state([1.0, 3.0], 0.0, [2.8, 3.0])  # 1.8 m ahead, standing; its route leads through the robot
    s = replace(s, humans=(replace(s.target, max_speed=1.2, remaining_route=np.array([[2.8, 3.0], [0.5, 3.0]])),))
    ex = OracleExpert(STILL)
    ex.act(s)
    assert ex.last_info["closest_ahead"] < ex.config.backup_distance
    assert ex.last_info["mode"] != "backup" and ex.last_info["forward"] > 0
    old = OracleExpert(replace(STILL, backup_hold_within=99.0))
    old.act(s)
    assert old.last_info["mode"] == "backup"


def test_an_end_spot_sees_past_low_furniture_only_with_its_legs():
    s = _finished(make_state([1.0, 3.0], 0.0, [3.0, 3.0]), visible_px=0)
    occ = s.grid.occupied.copy()
    occ[28:33, 19:21] = True  # a table across the line at x = 2.0
    opaque = occ.copy()
    opaque[28:33, 19:21] = False  # too low to hide a person's upper body
    s = replace(s, grid=replace(s.grid, occupied=occ, opaque=opaque))
    ex = OracleExpert()
    p = s.robot.position
    assert ex._sees(s, p) and not ex._sees(s, p, whole=True)
