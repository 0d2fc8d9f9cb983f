"""The world core: tracking, events, statuses, results and determinism."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from world_test_helpers import SCENARIO_DIR, make_world

from comms import obstacle_geometry
from comms.messages import AgentStatus, EventKind, MotionColumn, MotionKind, ObstacleShape
from comms.trajectory import BSpline
from launch.benchmarks.world import commit_straight, straight_line_control_points
from world.scenarios import expand, load_scenario
from world.sim import World, attitude_from_acceleration, write_result

SHIPPED = sorted(SCENARIO_DIR.glob("*.yaml"))


def fly(world: World, speed: float = 3.0, ticks: int | None = None) -> list:
    """Fly every flying agent straight at its goal until done (or for `ticks` ticks)."""
    events = []
    k = 0
    while not world.done() and (ticks is None or k < ticks):
        for i in world.flying():
            commit_straight(world, i, speed, world.scenario.limits.horizon)
        events += world.advance()
        k += 1
    return events


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_builds_and_steps(path):
    w = World(expand(load_scenario(path)))
    fly(w, ticks=3)
    assert w.tick == 3 and abs(w.t - 3 * w.tick_dt) < 1e-12
    for i in range(w.n_agents):
        s = w.state(i)
        assert np.all(np.isfinite(s.position)) and abs(np.linalg.norm(s.quaternion) - 1) < 1e-9
        pts = w.scan(i)
        assert pts.dtype == np.float32 and pts.shape[1] == 3 and len(pts) <= w.scenario.sensing.max_points


def test_hovers_at_start_before_any_commit():
    w = make_world([([1, 2, 3], [5, 0, 0])])
    for _ in range(5):
        w.advance()
    s = w.state(0)
    np.testing.assert_array_equal(s.position, [1, 2, 3])
    np.testing.assert_array_equal(s.velocity, 0)
    np.testing.assert_array_equal(s.quaternion, [1, 0, 0, 0])


def test_kinematic_tracking_follows_the_committed_spline():
    w = make_world([([0, 0, 0], [50, 0, 0])])
    rng = np.random.default_rng(0)
    cp = np.cumsum(rng.normal(scale=0.3, size=(10, 3)), axis=0)
    cp -= cp[0]
    spline = BSpline(1.0)
    w.commit(0, 0.0, cp, 1.0)
    for _ in range(10):
        w.advance()
        s = w.state(0)
        np.testing.assert_allclose(s.position, spline.evaluate(cp, w.t)[0], atol=1e-12)
        np.testing.assert_allclose(s.velocity, spline.evaluate(cp, w.t, 1)[0], atol=1e-12)
        np.testing.assert_allclose(s.acceleration, spline.evaluate(cp, w.t, 2)[0], atol=1e-12)
        # The mocap body (what LiDARs and viewers see) is where the state says.
        np.testing.assert_allclose(w.data.xpos[w.index.drone_body[0]], s.position)
    events = []
    for _ in range(10):  # past the end, no newer commit: braked to rest (tests/world/test_world_hung.py)
        events += w.advance()
    assert [e.kind.value for e in events] == ["hung"]
    v_end = spline.evaluate(cp, 1.0, 1)[0]
    speed = np.linalg.norm(v_end)
    decel = min(w.a_max[k] / abs(v_end[k] / speed) for k in range(3) if v_end[k] != 0)
    s = w.state(0)
    np.testing.assert_allclose(s.position, cp[-1] + v_end * speed / (2 * decel), atol=1e-12)
    np.testing.assert_array_equal(s.velocity, 0)
    np.testing.assert_array_equal(s.acceleration, 0)


def test_future_commit_takes_over_at_its_t0_and_stale_commits_are_refused():
    w = make_world([([0, 0, 0], [50, 0, 0])])
    first = straight_line_control_points(np.zeros(3), [1.0, 0, 0], 1.0)
    second = straight_line_control_points([0.1, 1.0, 0], [0, 1.0, 0], 1.0)
    assert w.commit(0, 0.0, first, 1.0)
    assert w.commit(0, 0.1, second, 1.0)  # in the future
    w.advance()  # t = 1/15 < 0.1: still the first
    np.testing.assert_allclose(w.state(0).position, [w.t, 0, 0], atol=1e-12)
    w.advance()  # t = 2/15 > 0.1: the second, from its own t0
    np.testing.assert_allclose(w.state(0).position, [0.1, 1.0 + (w.t - 0.1), 0], atol=1e-12)
    assert not w.commit(0, 0.05, first, 1.0)  # older than the one flown


def test_commit_validation():
    w = make_world([([0, 0, 0], [5, 0, 0])])
    with pytest.raises(ValueError, match=r"\(10, 3\)"):
        w.commit(0, 0.0, np.zeros((9, 3)), 1.0)
    with pytest.raises(ValueError):
        w.commit(0, 0.0, np.full((10, 3), np.nan), 1.0)
    with pytest.raises(ValueError, match="duration"):
        w.commit(0, 0.0, np.zeros((10, 3)), 0.0)


def test_collide_scene_collides_head_on_under_a_straight_planner():
    w = World(expand(load_scenario(SCENARIO_DIR / "collide.yaml")))
    events = fly(w, speed=2.0)
    collisions = [e for e in events if e.kind is EventKind.COLLISION]
    assert {(e.agent, e.partner) for e in collisions} == {(0, "agent:1"), (1, "agent:0")}
    assert w.status(0) is AgentStatus.COLLIDED and w.status(1) is AgentStatus.COLLIDED
    # They meet in the middle: centres 2d apart after each flew (10 - 2d) / 2 at 2 m/s.
    t_expected = (10 - 0.3) / 2 / 2.0
    assert abs(collisions[0].t - t_expected) <= w.physics_dt + 1e-9
    assert abs(w.state(0).position[0]) < 0.2
    r = w.result()
    assert r["success"] is False
    assert r["agents"][0]["collisions"][0]["with"] == "agent:1"
    assert w.done()


def test_empty_crossing_succeeds_with_travel_times():
    w = World(expand(load_scenario(SCENARIO_DIR / "empty-crossing.yaml")))
    events = fly(w, speed=3.0)
    assert w.done() and all(w.status(i) is AgentStatus.REACHED for i in range(4))
    assert sum(e.kind is EventKind.REACHED for e in events) == 4
    r = w.result({"planner": "straight"})
    assert r["success"] is True and r["planner"] == "straight"
    for a in r["agents"]:
        # 10 m at 3 m/s, stopping within the 0.3 m tolerance.
        assert abs(a["travel_time_s"] - (10 - 0.3) / 3.0) < 0.02
        assert a["min_distance_agents_m"] >= 2.0 - 1e-9
        assert a["min_distance_obstacles_m"] is None and a["margin_breaches"] == 0


def test_margin_breach_counted_apart_from_collisions():
    obstacle = {
        "shape": "cylinder",
        "center": [2.5, 0.5 + 0.2, 0],
        "radius": 0.5,
        "half_length": 2.0,
        "axis": [0, 0, 1],
    }  # passes 0.2 m from the drone's path: inside 2d, outside d
    w = make_world([([0, 0, 0], [5, 0, 0])], obstacles=[obstacle])
    events = fly(w)
    assert w.status(0) is AgentStatus.REACHED
    assert [e.kind for e in events].count(EventKind.BREACH) == 1
    a = w.result()["agents"][0]
    assert a["margin_breaches"] == 1 and not a["collided"]
    assert abs(a["min_distance_obstacles_m"] - 0.2) < 1e-3


def test_collision_with_an_obstacle_stops_the_drone():
    w = make_world(
        [([0, 0, 0], [5, 0, 0])], obstacles=[{"shape": "sphere", "center": [2.5, 0, 0], "radius": 0.5}]
    )
    events = fly(w)
    (col,) = [e for e in events if e.kind is EventKind.COLLISION]
    assert col.partner == "obstacle:0" and w.status(0) is AgentStatus.COLLIDED
    stop = w.state(0).position.copy()
    assert abs(stop[0] - (2.5 - 0.5 - 0.15)) < 3.0 * w.physics_dt + 1e-9
    w.commit(0, w.t, straight_line_control_points(stop, [1, 0, 0], 1.0), 1.0)  # ignored
    w.advance()
    np.testing.assert_array_equal(w.state(0).position, stop)


def test_kill_keeps_flying_the_last_trajectory_then_holds():
    w = make_world([([0, 0, 0], [50, 0, 0]), ([0, 5, 0], [5, 5, 0])])
    w.commit(0, 0.0, straight_line_control_points(np.zeros(3), [1.0, 0, 0], 1.0), 1.0)
    ev = w.kill(0)
    assert ev.kind is EventKind.KILLED and w.status(0) is AgentStatus.KILLED
    assert w.kill(0) is None  # already finished
    assert not w.commit(0, 0.0, np.zeros((10, 3)), 1.0)
    for _ in range(30):
        w.advance()
    np.testing.assert_allclose(w.state(0).position, [1.0, 0, 0], atol=1e-12)  # flew it to its end, holds
    w.kill(1, "lost")
    assert w.status(1) is AgentStatus.LOST and w.done()
    r = w.result()
    assert r["agents"][0]["killed"] == {"reason": "killed", "t": 0.0}
    assert r["agents"][1]["killed"]["reason"] == "lost"
    with pytest.raises(ValueError):
        w.kill(0, "bored")


def test_timeout_marks_the_flying_agents():
    w = make_world([([0, 0, 0], [50, 0, 0])], timeout_s=1.0)
    events = fly(w)
    assert w.done() and w.status(0) is AgentStatus.TIMED_OUT
    assert events[-1].kind is EventKind.TIMEOUT and abs(w.t - 1.0) < w.tick_dt


def test_dynamic_obstacles_move_on_their_trefoils():
    ex = expand(load_scenario(SCENARIO_DIR / "default.yaml"), n_agents=2)
    w = World(ex)
    for _ in range(9):
        w.advance()
    dynamic = [k for k, ob in enumerate(ex.obstacles) if ob.is_dynamic]
    assert dynamic
    for k in dynamic:
        expected = ex.obstacles[k].position(w.t)
        np.testing.assert_allclose(w.data.geom_xpos[w.index.obstacle_geom[k]], expected, atol=1e-12)
        np.testing.assert_allclose(w.poses()["obstacle_positions"][k], expected)


def test_obstacle_snapshot_is_the_obstacles_message_layout():
    ex = expand(load_scenario(SCENARIO_DIR / "corridor-d10-n8.yaml"), n_agents=2)
    w = World(ex)
    for _ in range(5):
        w.advance()
    snap = w.obstacle_snapshot()
    k = len(ex.obstacles)
    assert snap["t"] == w.t and snap["tick"] == 5
    assert snap["shapes"].shape == (k,) and snap["motion"].shape == (k, len(MotionColumn))
    for j, ob in enumerate(ex.obstacles):
        assert ObstacleShape(snap["shapes"][j]).name.lower() == ob.shape
        np.testing.assert_allclose(snap["centers"][j], ob.position(w.t))
        if ob.shape == "cylinder":
            np.testing.assert_allclose(snap["sizes"][j], [ob.radius, ob.half_length, 0.0])
            np.testing.assert_allclose(snap["axes"][j], ob.axis)
        assert (snap["motion"][j, MotionColumn.CODE] == int(MotionKind.TREFOIL)) == ob.is_dynamic
    # The expert's predictor reproduces the world's poses at any time from the message alone.
    for t in (0.0, w.t, 7.3):
        np.testing.assert_allclose(
            obstacle_geometry.motion_positions(snap["motion"], t), w.obstacle_centers(t), atol=1e-12
        )


def test_attitude_from_acceleration():
    np.testing.assert_allclose(attitude_from_acceleration(np.zeros(3)), [1, 0, 0, 0], atol=1e-12)
    q = attitude_from_acceleration(np.array([9.81, 0, 0]))  # 45 degrees about +y
    np.testing.assert_allclose(q, [np.cos(np.pi / 8), 0, np.sin(np.pi / 8), 0], atol=1e-9)


def test_crazyflie_world_places_the_free_bodies():
    w = World(expand(load_scenario(SCENARIO_DIR / "forest-d10-n8-crazyflie.yaml"), n_agents=3))
    fly(w, speed=1.0, ticks=5)
    for i in range(3):
        q = w.index.drone_qpos[i]
        np.testing.assert_allclose(w.data.qpos[q : q + 3], w.state(i).position)
        np.testing.assert_allclose(w.data.xpos[w.index.drone_body[i]], w.state(i).position)


def _run_default(seed: int) -> dict:
    w = World(expand(load_scenario(SCENARIO_DIR / "default.yaml"), n_agents=16, seed=seed))
    fly(w, ticks=40)
    for i in range(w.n_agents):
        w.scan(i)
    return w.result({"planner": "straight"})


def test_same_seed_same_result(tmp_path):
    a, b = _run_default(1), _run_default(1)
    assert a == b
    write_result(tmp_path / "a.json", a)
    write_result(tmp_path / "b.json", b)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]  # no temp files left
    loaded = json.loads((tmp_path / "a.json").read_text())
    assert loaded["scenario"] == "default" and loaded["seed"] == 1 and loaded["n_agents"] == 16
    assert list(loaded) == sorted(loaded)
    assert _run_default(2) != a


def test_result_extra_cannot_override_world_fields():
    w = make_world([([0, 0, 0], [5, 0, 0])])
    assert w.result({"latency_ms": {"p50": 1.0}})["latency_ms"] == {"p50": 1.0}
    with pytest.raises(ValueError, match="success"):
        w.result({"success": True})


def test_outside_region_share_counts_flight_round_the_scene():
    """Two drones cross a closed-corridor scene with its walls taken out: one through the box, one in
    a detour 3 m over it. Only the second counts ticks outside the region (more than 1 m beyond it)."""
    ex = expand(load_scenario(SCENARIO_DIR / "corridor-d10-n8.yaml"), n_agents=2, seed=1000)
    through = (np.array([-10.0, 0.0, 2.0]), np.array([10.0, 0.0, 2.0]))
    over = (np.array([-10.0, 2.0, 7.0]), np.array([10.0, 2.0, 7.0]))
    open_scene = dataclasses.replace(
        ex,
        obstacles=(),
        starts=np.array([through[0], over[0]]),
        goals=np.array([through[1], over[1]]),
    )
    w = World(open_scene)
    fly(w, speed=3.0)
    inside, outside = (a["outside_region_share"] for a in w.result()["agents"])
    assert inside == 0.0
    assert outside == 1.0
    # A scene without a region has no such share.
    empty = World(expand(load_scenario(SCENARIO_DIR / "empty-crossing.yaml")))
    fly(empty, ticks=2)
    assert all(a["outside_region_share"] is None for a in empty.result()["agents"])
