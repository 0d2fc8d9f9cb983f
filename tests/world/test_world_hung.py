"""Hung agents: a drone whose trajectory runs out with no newer commit is braked within a_max to
rest and marked `hung`; a new trajectory taking over marks it `resumed`. Real MuJoCo, the world's own
classes."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pytest
from world_test_helpers import make_world

from comms import codec
from comms.messages import AgentStatus, EventKind
from launch.benchmarks.world import straight_line_control_points
from world.node import WorldNode, WorldNodeConfig
from world.scenarios import expand, parse_scenario
from world.sim import Event, World
from world.tracking import crazyflie_scenario

A_MAX = np.array([20.0, 20.0, 9.6])  # world_test_helpers.BASE's limits
DT = 0.01  # the kinematic physics_dt: one state sample per inner step
START = np.array([0.0, 0.0, 5.0])
V0 = np.array([3.0, 0.0, -2.0])  # descending: z (a_max 9.6) is the binding axis


def _hang_world(**overrides: Any) -> World:
    """One drone on a straight 1 s line at V0 from START, goal far away; nothing commits after."""
    w = make_world([(list(START), [50, 0, 5])], **overrides)
    assert w.commit(0, 0.0, straight_line_control_points(START, V0, 1.0), 1.0)
    return w


class Samples(NamedTuple):
    t: np.ndarray  # (T,)
    p: np.ndarray  # (T, 3) positions
    v: np.ndarray  # velocities
    a: np.ndarray  # accelerations, as the world reports them
    events: list[Event]


def _sample(w: World, seconds: float, dt: float = DT) -> Samples:
    """Advance by `seconds` in steps of dt, recording drone 0's state after each."""
    ts, states, events = [], [], []
    for _ in range(round(seconds / dt)):
        events += w.advance(dt)
        ts.append(w.t)
        states.append(w.state(0))
    return Samples(
        np.array(ts),
        np.array([s.position for s in states]),
        np.array([s.velocity for s in states]),
        np.array([s.acceleration for s in states]),
        events,
    )


def _kinds(events: list[Event]) -> list[str]:
    return [e.kind.value for e in events]


def test_hung_drone_is_braked_within_a_max_to_rest_and_marked_once():
    w = _hang_world()
    ts, ps, vs, accs, events = _sample(w, 2.0)
    speed, u = np.linalg.norm(V0), V0 / np.linalg.norm(V0)
    decel = min(A_MAX[k] / abs(u[k]) for k in (0, 2))  # the binding axis's share of the deceleration
    t_rest = 1.0 + speed / decel
    end = START + V0  # where the trajectory ends

    # Sample by sample (every 10 ms), no axis changes velocity faster than its a_max...
    rates = np.abs(np.diff(vs, axis=0)) / np.diff(ts)[:, None]
    assert np.all(rates <= A_MAX * (1 + 1e-9)), rates.max(axis=0)
    # ... and the binding axis uses all of it: the shortest stop the limits allow.
    assert rates[:, 2].max() == pytest.approx(A_MAX[2], rel=1e-6)
    # The reported acceleration is the brake's, within a_max on every axis, opposite to the motion.
    braking = (ts > 1.0 + 1e-9) & (ts < t_rest - 1e-9)
    assert braking.sum() >= 10
    assert np.all(np.abs(accs) <= A_MAX * (1 + 1e-12))
    np.testing.assert_allclose(accs[braking], np.broadcast_to(-decel * u, accs[braking].shape), atol=1e-9)
    # Speed falls linearly from the end speed (no instantaneous stop), along the end velocity's line.
    np.testing.assert_allclose(
        np.linalg.norm(vs[braking], axis=1), speed - decel * (ts[braking] - 1.0), atol=1e-9
    )
    np.testing.assert_allclose(np.cross(ps[ts > 1.0] - end, u), 0.0, atol=1e-9)
    # At rest from t_rest on, |v|^2 / 2 decel past the trajectory's end, and it hovers there.
    rest = end + u * speed**2 / (2 * decel)
    after = ts >= t_rest + 1e-9
    np.testing.assert_array_equal(vs[after], 0.0)
    np.testing.assert_allclose(ps[after], np.repeat(rest[None], after.sum(), 0), atol=1e-9)
    np.testing.assert_array_equal(w.state(0).acceleration, 0.0)

    # Marked once, at the trajectory's end; still flying (judged as any drone).
    (hung,) = [e for e in events if e.kind is EventKind.HUNG]
    assert _kinds(events) == ["hung"]
    assert hung.agent == 0 and hung.t == 1.0 and hung.tick == 100
    assert w.status(0) is AgentStatus.FLYING
    (record,) = w.result()["agents"][0]["hangs"]
    assert record["t"] == 1.0 and record["resumed_t"] is None
    assert record["speed_mps"] == pytest.approx(speed) and record["deceleration_mps2"] == pytest.approx(decel)
    assert record["rest_t"] == pytest.approx(t_rest)


def _ticks(w: World, n: int) -> list[Event]:
    events = []
    for _ in range(n):
        events += w.advance()
    return events


def test_brake_is_deterministic_in_sim_time_whatever_the_step():
    """The brake starts at the trajectory's end, not at a tick: 1/15 s ticks and 1/150 s steps agree."""
    fine, coarse = _hang_world(), _hang_world()
    _sample(fine, 16 / 15, dt=1 / 150)  # mid-brake, at a time both sample
    events = _ticks(coarse, 16)
    assert [e.t for e in events] == [1.0]
    np.testing.assert_allclose(coarse.state(0).velocity, fine.state(0).velocity, atol=1e-9)
    assert 0 < np.linalg.norm(coarse.state(0).velocity) < np.linalg.norm(V0)
    _sample(fine, 14 / 15, dt=1 / 150)
    _ticks(coarse, 14)
    np.testing.assert_allclose(coarse.state(0).position, fine.state(0).position, atol=1e-9)
    # The same run twice: the same result, hang records included.
    again = _hang_world()
    _ticks(again, 30)
    assert again.result() == coarse.result()


def test_hung_drone_that_never_reaches_its_goal_times_out():
    w = _hang_world(timeout_s=3.0)
    events = []
    while not w.done():
        events += w.advance()
    assert w.status(0) is AgentStatus.TIMED_OUT
    assert _kinds(events) == ["hung", "timeout"]
    a = w.result()["agents"][0]
    assert a["status"] == "timed_out" and not a["reached"] and len(a["hangs"]) == 1


def test_commit_after_a_hang_resumes_and_a_second_hang_is_marked_again():
    w = _hang_world()
    events = _sample(w, 1.5).events
    assert _kinds(events) == ["hung"]
    here = w.state(0).position.copy()
    t_commit = w.t
    assert w.commit(0, t_commit, straight_line_control_points(here, [0, 2.0, 0], 0.5), 0.5)
    ts, _, vs, _, events = _sample(w, 1.0)
    resumed = [e for e in events if e.kind is EventKind.RESUMED]
    assert len(resumed) == 1 and resumed[0].t == t_commit and resumed[0].agent == 0
    # The new trajectory is flown (not the brake's hover) ...
    flown = vs[ts <= t_commit + 0.5 - 1e-9]
    assert len(flown) >= 40
    np.testing.assert_allclose(flown, np.broadcast_to([0, 2.0, 0], flown.shape), atol=1e-9)
    # ... and when it runs out too, a second hang is marked and braked.
    assert _kinds(events) == ["resumed", "hung"]
    assert [e.t for e in events][1] == pytest.approx(t_commit + 0.5)
    np.testing.assert_array_equal(vs[-1], 0.0)
    first, second = w.result()["agents"][0]["hangs"]
    assert first["resumed_t"] == t_commit and second["resumed_t"] is None


def test_future_commit_resumes_at_its_t0():
    w = _hang_world()
    _sample(w, 1.5)
    here = w.state(0).position.copy()
    t0 = w.t + 0.055  # not on a sample: the takeover is at t0 itself
    assert w.commit(0, t0, straight_line_control_points(here, [1.0, 0, 0], 1.0), 1.0)
    events = _sample(w, 0.2).events
    assert _kinds(events) == ["resumed"] and events[0].t == t0
    assert w.result()["agents"][0]["hangs"][0]["resumed_t"] == t0


def test_recommitting_an_ended_trajectory_leaves_it_hung():
    """The expert may re-send a kept plan: an ended trajectory gives nothing to fly, so no resume."""
    cp = straight_line_control_points(START, V0, 1.0)
    w, ref = _hang_world(), _hang_world()
    _sample(w, 1.05)
    _sample(ref, 1.05)
    events = []
    for _ in range(30):
        assert w.commit(0, 0.0, cp, 1.0)
        events += w.advance(DT)
        ref.advance(DT)
        np.testing.assert_array_equal(w.state(0).position, ref.state(0).position)
    assert events == [] and len(w.result()["agents"][0]["hangs"]) == 1


def test_reached_drone_keeps_the_hold_at_its_last_end_point():
    w = make_world([([0, 0, 0], [1, 0, 0])])
    cp = straight_line_control_points(np.zeros(3), [3.0, 0, 0], 1.0)
    w.commit(0, 0.0, cp, 1.0)
    ts, _, vs, _, events = _sample(w, 1.5)
    assert w.status(0) is AgentStatus.REACHED and _kinds(events) == ["reached"]
    np.testing.assert_allclose(w.state(0).position, cp[-1], atol=1e-12)  # unchanged: the hold at rest
    before, after = vs[ts < 1.0 - 1e-9], vs[ts > 1.0 + 1e-9]
    assert np.linalg.norm(before[-1]) == pytest.approx(3.0) and np.all(after == 0.0)  # stops at once
    assert w.result()["agents"][0]["hangs"] == []


def test_killed_drone_keeps_the_hold_and_a_lost_one_is_braked():
    w = make_world([([0, 0, 5], [50, 0, 5]), ([0, 5, 5], [50, 5, 5])])
    for i in (0, 1):
        w.commit(i, 0.0, straight_line_control_points(w.state(i).position, [3.0, 0, 0], 1.0), 1.0)
    w.advance()
    w.kill(0)
    w.kill(1, "lost")
    events = []
    for _ in range(30):
        events += w.advance()
    np.testing.assert_allclose(w.state(0).position, [3.0, 0, 5], atol=1e-12)  # killed: unchanged hold
    # Lost (what a SIGSTOPped agent becomes after one lease): braked at 20 m/s^2, 0.225 m past its end.
    np.testing.assert_allclose(w.state(1).position, [3.0 + 9.0 / 40.0, 5, 5], atol=1e-9)
    assert [(e.kind.value, e.agent, e.t) for e in events] == [("hung", 1, 1.0)]
    r = w.result()["agents"]
    assert r[0]["hangs"] == [] and len(r[1]["hangs"]) == 1 and r[1]["status"] == "lost"


def test_a_drone_killed_while_braking_keeps_braking():
    w, ref = _hang_world(), _hang_world()
    _sample(w, 1.05)
    _sample(ref, 1.05)
    w.kill(0)
    _sample(w, 0.5)
    _sample(ref, 0.5)
    np.testing.assert_allclose(w.state(0).position, ref.state(0).position, atol=1e-12)  # no jump back
    assert w.status(0) is AgentStatus.KILLED


def test_hung_drone_braking_into_an_obstacle_collides():
    # The brake runs from x = 3 to 3.225; the sphere's surface is at 3.25: contact (d = 0.15) at 3.1.
    obstacle = {"shape": "sphere", "center": [3.35, 0, 5], "radius": 0.1}
    w = make_world([([0, 0, 5], [50, 0, 5])], obstacles=[obstacle])
    w.commit(0, 0.0, straight_line_control_points(w.state(0).position, [3.0, 0, 0], 1.0), 1.0)
    events = _sample(w, 1.5).events
    assert _kinds(events) == ["breach", "hung", "collision"] and w.status(0) is AgentStatus.COLLIDED
    assert w.state(0).position[0] == pytest.approx(3.1, abs=0.03)
    assert w.result()["agents"][0]["hangs"][0]["resumed_t"] is None


def test_crazyflie_hung_drone_is_braked_and_settles_at_rest():
    """Physics: the controller tracks the brake (its reference within a_max) to rest and hovers there."""
    w = World(expand(parse_scenario(crazyflie_scenario([([0, 0, 1], [20, 0, 1])]))))
    s = np.linspace(0.0, 1.0, 10)
    s[:3] = 0.0  # from rest, ending in motion along +x
    cp = np.array([0.0, 0, 1]) + s[:, None] * np.array([1.2, 0, 0])
    w.commit(0, 0.0, cp, 3.0)
    events, speeds = [], []
    for _ in range(45 + 60):  # the 3 s trajectory, then 4 s
        events += w.advance()
        speeds.append(np.linalg.norm(w.state(0).velocity))
    (hung,) = [e for e in events if e.kind is EventKind.HUNG]
    (record,) = w.result()["agents"][0]["hangs"]
    assert hung.t == 3.0 and record["deceleration_mps2"] == pytest.approx(2.0)  # a_max 2 on the x axis
    end_speed = record["speed_mps"]
    assert 0.5 < end_speed <= 1.0
    rest = cp[-1] + np.array([1, 0, 0]) * end_speed**2 / (2 * 2.0)
    assert np.linalg.norm(w.state(0).position - rest) < 0.01 and speeds[-1] < 0.01
    # The body lags the brake's deceleration step (measured: 0.14 m behind at worst, against 0.30 m behind
    # the old stop at the end point), then settles on it.
    assert w.status(0) is AgentStatus.FLYING and w.tracking(0)["tracking_max_m"] < 0.2


class _FakeBus:
    """What WorldNode uses of comms.bus.Bus, publishing through the real codec (the wire's checks)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, dict]] = []

    def mailbox(self, kind: str, key: str) -> None:
        return None

    def declare_presence(self, key: str) -> None:
        pass

    def watch_presence(self, key: str, on_join: Any, on_leave: Any) -> None:
        pass

    def subscribe(self, kind: str, key: str, handler: Any) -> None:
        pass

    def publish(self, kind: str, key: str, payload: dict) -> None:
        codec.encode(kind, payload)  # MessageError for a kind the schema does not list
        self.sent.append((kind, dict(payload)))


def test_world_node_publishes_the_hang_and_keeps_it_in_the_result():
    w = _hang_world()
    events = []
    for _ in range(20):
        events += w.advance()
    events += [w.kill(0, "lost")]
    bus = _FakeBus()
    node = WorldNode(w, bus, WorldNodeConfig(sim_time=True))  # type: ignore[arg-type]
    node._publish_world(events)
    published = [msg["kind"] for kind, msg in bus.sent if kind == "event"]
    assert published == [EventKind.HUNG.value, EventKind.LOST.value]  # the real codec accepts both
    doc = w.result({"events": [ev.to_dict() for ev in w.events]})
    assert [e["kind"] for e in doc["events"]] == ["hung", "lost"]
