"""agent/node.py's fault behaviour, without Zenoh: a stand-in Bus feeds the node's handlers directly.

A silent neighbour leaves the graph after the staleness bound (and is no longer waited for in sim
time), a dead one at once; the world's departure stops the node; and a layer message is aggregated
only for the tick right after the one it claims, never later (a delayed message is not aggregated).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from agent.node import AgentNode, NodeConfig
from agent.planners.base import Inference, Plan
from comms import keys
from comms.keys import N_LAYERS
from comms.messages import PlanStatus


class FakeBus:
    """What AgentNode asks of a Bus, with the handlers kept so the test can call them."""

    def __init__(self) -> None:
        self.handlers: dict[str, Callable[[str, dict], None]] = {}
        self.on_join: Callable[[str], None] | None = None
        self.on_leave: Callable[[str], None] | None = None
        self._alive: set[str] = set()
        self.published: list[tuple[str, dict]] = []

    def mailbox(self, kind: str, key_expr: str) -> Any:
        from comms.bus import Mailbox

        return Mailbox()

    def declare_presence(self, key: str) -> None:
        pass

    def subscribe(self, kind: str, key_expr: str, handler: Callable[[str, dict], None]) -> None:
        self.handlers[kind] = handler

    def watch_presence(self, key_expr: str, on_join: Any = None, on_leave: Any = None) -> None:
        self.on_join, self.on_leave = on_join, on_leave

    def alive(self) -> set[str]:
        return set(self._alive)

    def publish(self, kind: str, key: str, msg: dict) -> None:
        self.published.append((key, msg))

    # test side
    def join(self, key: str) -> None:
        self._alive.add(key)
        self.on_join(key)

    def leave(self, key: str) -> None:
        self._alive.discard(key)
        self.on_leave(key)


class RecordingPlanner:
    """Uses layers; records the neighbours (and their features) it was given at each tick."""

    name = "recording"
    uses_layers = True
    privileged = False
    reads_scan = True

    def __init__(self) -> None:
        self.config = type("C", (), {"sensing_range": 100.0, "horizon": 1.0})()
        self.heard: dict[int, dict[int, np.ndarray]] = {}

    def infer(self, scan: Any, neighbours: dict[int, np.ndarray]) -> Inference:
        self.heard[scan.tick] = {k: np.array(v) for k, v in neighbours.items()}
        return Inference(np.zeros(30), outgoing=np.zeros((N_LAYERS, 5), np.float32))

    def project(self, scan: Any, inference: Inference) -> Plan:
        return Plan(np.zeros(30), PlanStatus.OK)


def scan_msg(tick: int) -> dict:
    z = np.zeros(3)
    return {"tick": tick, "t": tick / 15, "points": np.zeros((0, 3)), "position": z, "velocity": z,
            "acceleration": z, "quaternion": np.array([1.0, 0, 0, 0]), "goal": np.ones(3)}  # fmt: skip


def send_layers(bus: FakeBus, sender: int, tick: int) -> None:
    for k in range(1, N_LAYERS + 1):
        msg = {"tick": tick, "position": np.zeros(3), "features": np.full(5, 10 * tick + k, np.float32)}
        bus.handlers["layer"](keys.layer(sender, k), msg)


def make_node(sim_time: bool, **config: Any) -> tuple[AgentNode, FakeBus, RecordingPlanner]:
    bus, planner = FakeBus(), RecordingPlanner()
    node = AgentNode(NodeConfig(agent_id=0, sim_time=sim_time, **config), planner, bus)  # type: ignore[arg-type]
    bus.join(keys.WORLD_PRESENCE)
    for peer in (1, 2):
        bus.join(keys.presence(peer))
    return node, bus, planner


def plan_ticks_with_peer_2_silent(stale_after_s: float) -> tuple[float, AgentNode]:
    """Plan ticks 1-3 in sim time while peer 1 answers and peer 2 went silent after tick 0; returns
    the wall time ticks 2 and 3 took."""
    node, bus, planner = make_node(True, neighbour_wait_s=1.0, stale_after_s=stale_after_s)
    send_layers(bus, 1, 0)
    send_layers(bus, 2, 0)  # then 2 goes silent (SIGSTOPped: its token stays until its lease)
    send_layers(bus, 1, 1)
    node.step(scan_msg(1))
    started = time.monotonic()
    for tick in (2, 3):
        node.step(scan_msg(tick))
        send_layers(bus, 1, tick)
    return time.monotonic() - started, node


def test_a_silent_neighbour_is_dropped_after_the_staleness_bound_and_not_waited_for() -> None:
    elapsed, node = plan_ticks_with_peer_2_silent(stale_after_s=0.2)
    assert elapsed < 0.8, "waited the full neighbour deadline for a stale peer"
    assert node.stats.neighbour_wait_timeouts == 1  # tick 2 waited (the bound) for it, tick 3 did not
    dropped = [e for e in node.stats.peer_events if e["event"] == "dropped"]
    assert [(e["peer"], e["reason"]) for e in dropped] == [(2, "stale")]
    # It speaks again: back in the graph, logged.
    send_layers(node.bus, 2, 3)  # type: ignore[arg-type]
    assert node.stale_peers(3) == set()
    assert node.stats.peer_events[-1]["event"] == "rejoined" and node.stats.peer_events[-1]["peer"] == 2


def test_without_a_short_bound_the_silent_neighbour_costs_every_wait() -> None:
    elapsed, node = plan_ticks_with_peer_2_silent(stale_after_s=5.0)
    assert elapsed >= 2.0 and node.stats.neighbour_wait_timeouts == 2
    assert not node.stats.peer_events
    # Each wait that ran out says which tick and whom it went without.
    misses = node.stats.summary()["neighbour_wait_misses"]
    assert [(m["tick"], m["missing"]) for m in misses] == [(2, [2]), (3, [2])]
    assert all(m["waited_s"] >= 0.9 for m in misses)


def test_no_wait_outlasts_its_tick_once_the_world_sent_a_newer_scan() -> None:
    node, bus, planner = make_node(True, neighbour_wait_s=1.0, stale_after_s=5.0)
    send_layers(bus, 1, 0)  # 2's tick-0 messages were lost on the way
    node.scans._put(keys.scan(0), scan_msg(2))  # the world already moved on to tick 2
    started = time.monotonic()
    node.step(scan_msg(1))
    assert time.monotonic() - started < 0.5 and node.stats.neighbour_wait_timeouts == 1
    assert set(planner.heard[1]) == {1}


def test_a_dead_neighbour_leaves_the_graph_at_once() -> None:
    node, bus, planner = make_node(False)
    send_layers(bus, 1, 4)
    send_layers(bus, 2, 4)
    bus.leave(keys.presence(2))
    node.step(scan_msg(5))
    assert set(planner.heard[5]) == {1}
    assert [(e["peer"], e["event"], e["reason"]) for e in node.stats.peer_events] == [
        (2, "dropped", "presence")
    ]
    send_layers(bus, 2, 5)  # a message still in flight from the dead peer rejoins nothing
    assert node.stats.peer_events[-1]["event"] == "dropped"
    bus.leave(keys.presence(0))  # its own token going as its Bus closes is no peer event
    assert len(node.stats.peer_events) == 1


def test_the_worlds_departure_stops_the_node() -> None:
    node, bus, _ = make_node(False)
    runner = threading.Thread(target=node.run, daemon=True)
    runner.start()
    time.sleep(0.1)
    assert runner.is_alive()
    bus.leave(keys.WORLD_PRESENCE)
    runner.join(timeout=1.0)
    assert not runner.is_alive() and node.world_gone.is_set()


def test_a_world_token_that_lapses_while_its_scans_still_come_does_not_stop_the_node() -> None:
    """On a starved machine the world's session can miss its liveliness lease while the world lives:
    the token goes, its scans keep coming, and the token comes back. The agent must fly on."""
    node, bus, _ = make_node(False, world_gone_confirm_s=0.2)
    runner = threading.Thread(target=node.run, daemon=True)
    runner.start()
    bus.leave(keys.WORLD_PRESENCE)
    for tick in range(8):  # 0.8 s of scans, four confirmation windows
        node.scans._put(keys.scan(0), scan_msg(tick))
        time.sleep(0.1)
    assert runner.is_alive() and not node.world_gone.is_set()
    bus.join(keys.WORLD_PRESENCE)  # the session reconnected: present again
    time.sleep(0.4)
    assert runner.is_alive() and node.stats.world_token_lapses == 1 and node.stats.plans == 8
    # A real departure after that is still seen: no token, no scans.
    started = time.monotonic()
    bus.leave(keys.WORLD_PRESENCE)
    runner.join(timeout=1.0)
    assert not runner.is_alive() and node.world_gone.is_set()
    assert 0.2 <= time.monotonic() - started < 1.0


def test_a_world_token_never_seen_does_not_stop_the_node() -> None:
    bus = FakeBus()
    node = AgentNode(NodeConfig(agent_id=0), RecordingPlanner(), bus)  # type: ignore[arg-type]
    bus.on_leave(keys.WORLD_PRESENCE)  # a leave without a join (a delete seen before its put)
    assert not node.stop.is_set()


@pytest.mark.parametrize("sim_time", [False, True])
def test_a_message_older_than_its_tick_is_never_aggregated(sim_time: bool) -> None:
    node, bus, planner = make_node(sim_time, neighbour_wait_s=0.2, stale_after_s=5.0)
    send_layers(bus, 1, 3)
    send_layers(bus, 2, 3)
    node.step(scan_msg(4))
    assert set(planner.heard[4]) == {1, 2}
    assert planner.heard[4][1][0, 0] == 31  # layer 1 of tick 3
    # Peer 2's tick-4 messages are delayed: they arrive only while tick 6 is planned. A message claims
    # tick 4, so it may be used for tick 5 alone: at tick 6 it is too old, and peer 2 is left out.
    send_layers(bus, 1, 5)
    send_layers(bus, 2, 4)
    node.step(scan_msg(6))
    assert set(planner.heard[6]) == {1}
    assert planner.heard[6][1][0, 0] == 51
    # Nor is a message claiming the tick being planned (or a later one) used: unit delay.
    send_layers(bus, 1, 7)
    node.step(scan_msg(7))
    assert planner.heard[7] == {}


class StubRoutes:
    """What the node asks of its LayerRoutes, with the routed drones and their declaration times set
    by the test (the start-up wildcard gone)."""

    wildcard_up = False

    def __init__(self, routed_since: dict[int, float]) -> None:
        self.since = routed_since

    def routed(self) -> set[int]:
        return set(self.since)

    def routed_since(self) -> dict[int, float]:
        return dict(self.since)


def test_with_routes_only_a_routed_peer_goes_stale_counted_from_its_route() -> None:
    node, bus, _ = make_node(True, neighbour_wait_s=1.0, stale_after_s=0.2)
    send_layers(bus, 1, 0)
    send_layers(bus, 2, 0)  # heard through the start-up wildcard, then out of reach: not routed
    node.routes = StubRoutes({1: time.monotonic()})  # type: ignore[assignment]
    time.sleep(0.3)
    assert node.stale_peers(1) == {1}  # routed, silent past the bound
    node.routes.since[2] = time.monotonic()  # 2 comes into reach: its silence counts from now
    assert node.stale_peers(1) == {1}
    time.sleep(0.3)
    assert node.stale_peers(1) == {1, 2}
    assert [(e["peer"], e["reason"]) for e in node.stats.peer_events] == [(1, "stale"), (2, "stale")]


def test_a_wait_is_not_run_out_by_a_peer_it_was_not_waiting_for() -> None:
    """Peer 2 is routed but beyond R (not a neighbour) and goes silent; the wait for peer 1's late
    messages sees 2 turn stale meanwhile: that wait still got all it waited for."""
    node, bus, planner = make_node(True, neighbour_wait_s=2.0, stale_after_s=0.3)
    now = time.monotonic()
    node.routes = StubRoutes({1: now, 2: now})  # type: ignore[assignment]
    near, far = np.zeros(3), np.array([1000.0, 0.0, 0.0])
    node._positions_by_tick[1] = {0: near, 1: near, 2: far}
    node._flying_by_tick[1] = {0, 1, 2}
    send_layers(bus, 1, 0)
    send_layers(bus, 2, 0)  # then 2 goes silent
    time.sleep(0.2)
    send_layers(bus, 1, 0)  # 1 still speaks (a repeat): it stays fresh for the wait below
    late = threading.Timer(0.25, send_layers, (bus, 1, 1))  # 2 turns stale before this comes
    late.start()
    node.step(scan_msg(2))
    late.join()
    assert set(planner.heard[2]) == {1}
    assert node.stats.neighbour_wait_timeouts == 0, node.stats.neighbour_wait_misses
    assert 2 in node.stale_peers(1)
