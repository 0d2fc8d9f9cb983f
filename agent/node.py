"""One drone's process: the adapter between comms (Zenoh) and a planner.

Data path: swarm/<id>/scan -> planner.infer (with the neighbours' layer messages of the previous
tick) -> swarm/<id>/layer<k> -> planner.project (the QP) -> swarm/<id>/traj. Zenoh callbacks only
store messages (newest scan, neighbour table); planning runs on the main thread, so a slow QP
never blocks message handling.

Faults (docs/faults.md): a neighbour leaves this agent's graph when its presence token goes
(SIGKILL: milliseconds; a hung process: about one lease) or when it has been silent for
`NodeConfig.stale_after_s` (then it is no longer waited for, until it speaks again); every such change
is logged in the agent's stats (`peer_events`). In sim time no wait for neighbours outlasts its tick:
once the world has sent a newer scan (it gave up on this tick, e.g. a message was lost) the agent plans
with what it has. When the world's token goes (the world died, hung past
its lease, or finished) and no scan has come for `NodeConfig.world_gone_confirm_s` since, the agent stops
planning and exits cleanly (exit code 0, stats written). The second signal is there because a token can
lapse while its owner lives: on a starved machine a session misses its liveliness lease (seen with 16
learned agents on 2 cores), and a world still sending scans is not gone.
In real time with plan slots (agent/plan_slots.py) the agent holds one of the machine's slots while it
plans, and takes its newest scan once it has one.
Aggregation is unit delay only: a layer message is used for the tick after the one it claims, never
later (comms/neighbours.py), so a delayed or replayed message is never aggregated into a newer tick.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.plan_slots import PlanSlots
from agent.planners import Plan, Planner, ScanInput
from agent.planners.base import wire_commit
from comms import keys
from comms.bus import Bus
from comms.layer_routes import LayerRoutes, RouteConfig
from comms.neighbours import NeighbourTable
from comms.session import ZenohOptions

log = logging.getLogger(__name__)

# Sim time with layer routes: a peer the world placed this much beyond R is waited for too (positions
# on the wire and in the poses are the same numbers; the slack only keeps float noise from mattering).
AWAIT_SLACK_M = 0.25
# How many of the neighbour waits that ran out an agent's stats describe (which tick, whom it missed).
MISSES_KEPT = 8


@dataclass
class AgentStats:
    """What one agent measured of itself; written to its stats file at exit."""

    plans: int = 0
    plan_ms: list[float] = field(default_factory=list)
    # The planning thread's CPU time per plan: beside plan_ms (wall) it tells waiting for a core on a
    # loaded machine from the plan's own cost.
    plan_cpu_ms: list[float] = field(default_factory=list)
    # Sums over plans of the planning thread's CPU per stage, where the planner reports it (its
    # timings' cpu_* entries: the learned planner's guide, features, pointnet, layers, corridor, qp).
    stage_cpu_ms: dict[str, float] = field(default_factory=dict)
    statuses: dict[str, int] = field(default_factory=dict)
    skipped_scans: int = 0  # scans superseded by a newer one before planning started
    slot_wait_ms: list[float] = field(default_factory=list)  # real time with plan slots: per plan
    slot_bypasses: int = 0  # plans made without a slot, its holder hung (agent/plan_slots.py)
    neighbours_heard: int = 0  # sum over plans of the neighbours whose messages were aggregated
    neighbour_wait_timeouts: int = 0
    # The first few of those waits: {"tick", "missing": the awaited peers not heard, "waited_s"}.
    neighbour_wait_misses: list[dict] = field(default_factory=list)
    privileged_wait_timeouts: int = 0  # expert, sim time: obstacles or lower-id plans not in by the deadline
    # Each peer leaving or re-entering this agent's graph: {"peer", "event": "dropped" | "rejoined",
    # "reason": "presence" | "stale" | "message", "wall": time.time(), "tick": the newest scan's tick}.
    peer_events: list[dict] = field(default_factory=list)
    exit_reason: str = "signal"  # "signal" (SIGTERM/SIGINT) or "world_gone"
    world_token_lapses: int = 0  # the world's token went while its scans still came (not gone)

    def record(self, plan: Plan, elapsed_ms: float, cpu_ms: float) -> None:
        self.plans += 1
        self.plan_ms.append(elapsed_ms)
        self.plan_cpu_ms.append(cpu_ms)
        for key, ms in plan.timings.items():
            if key.startswith("cpu_"):
                stage = key.removeprefix("cpu_")
                self.stage_cpu_ms[stage] = self.stage_cpu_ms.get(stage, 0.0) + ms
        self.statuses[plan.status.value] = self.statuses.get(plan.status.value, 0) + 1

    def summary(self) -> dict:
        def percentiles(values: list[float]) -> dict[str, float]:
            ms = np.asarray(values) if values else np.zeros(1)
            return {p: float(np.percentile(ms, q)) for p, q in (("p50", 50), ("p90", 90), ("p99", 99))}

        return {
            "plans": self.plans,
            "plan_ms": percentiles(self.plan_ms),
            "plan_cpu_ms": {**percentiles(self.plan_cpu_ms), "mean": float(np.mean(self.plan_cpu_ms or 0.0))},
            # Mean CPU per plan of each stage; what plan_cpu_ms's mean has beyond their sum is the
            # node's own share (neighbour table, publishing).
            "stage_cpu_ms": {
                stage: ms / max(1, self.plans) for stage, ms in sorted(self.stage_cpu_ms.items())
            },
            "statuses": dict(sorted(self.statuses.items())),
            "skipped_scans": self.skipped_scans,
            **(
                {"slot_wait_ms": percentiles(self.slot_wait_ms), "slot_bypasses": self.slot_bypasses}
                if self.slot_wait_ms
                else {}
            ),
            "mean_neighbours": self.neighbours_heard / max(1, self.plans),
            "neighbour_wait_timeouts": self.neighbour_wait_timeouts,
            "neighbour_wait_misses": list(self.neighbour_wait_misses),
            "privileged_wait_timeouts": self.privileged_wait_timeouts,
            "peer_events": list(self.peer_events),
            "exit_reason": self.exit_reason,
            "world_token_lapses": self.world_token_lapses,
        }


@dataclass(frozen=True)
class NodeConfig:
    agent_id: int
    sim_time: bool = False
    # Sim time: how long to wait for the neighbours' previous-tick layer messages before planning
    # without the missing ones (a dead neighbour's token outlives it by up to the lease).
    neighbour_wait_s: float = 2.0
    # A peer whose messages (layers; trajectories for the expert) stopped for this many wall seconds is
    # dropped from the graph: not waited for in sim time and its stored messages forgotten, until it
    # speaks again. As long as the neighbour wait, so a slow peer is still waited for one full wait (as
    # before), but a hung one costs one wait in all, not one per tick until its lease runs out.
    stale_after_s: float = 2.0
    stats_path: Path | None = None
    # The world's token gone and no scan for this long: the world is gone (module doc). Well inside the
    # launcher's bound on exits after a world kill (launch/run/supervise.py WORLD_LOSS_EXIT_BOUND_S, 2 s).
    world_gone_confirm_s: float = 0.5
    # Layer messages from the drones near this one only (comms/layer_routes.py), routed by the world's
    # poses; None subscribes to every drone's layers (one wildcard: the benchmarks' baseline).
    routes: RouteConfig | None = None
    # Real time: plan only while holding one of this many slots shared by the machine's agents, flock'd
    # files in plan_slot_dir (agent/plan_slots.py); 0: no slots.
    plan_slots: int = 0
    plan_slot_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.plan_slots < 0:
            raise ValueError(f"plan_slots must be >= 0 (0: none), got {self.plan_slots!r}")
        if self.plan_slots and self.sim_time:
            raise ValueError("plan slots serve real time only: in sim time the world waits for every plan")
        if self.plan_slots and self.plan_slot_dir is None:
            raise ValueError("plan slots need a directory shared by the machine's agents (plan_slot_dir)")
        if not self.neighbour_wait_s > 0 or not self.stale_after_s > 0:
            raise ValueError(
                f"neighbour_wait_s and stale_after_s must be positive seconds, got {self.neighbour_wait_s!r}"
                f" and {self.stale_after_s!r}"
            )
        if not self.world_gone_confirm_s >= 0:
            raise ValueError(f"world_gone_confirm_s must be >= 0 seconds, got {self.world_gone_confirm_s!r}")


class PrivilegedFeed:
    """The expert's privileged inputs: the world's exact obstacles and the other drones' committed
    trajectories. Only a planner that declares `privileged = True` gets one; the learned planner
    never subscribes to either key.

    Real time: delivered as they arrive. Sim time, so that a seed gives one result: before `infer`
    the planner gets this tick's obstacles and every trajectory of earlier ticks; before `project`
    (MADER's check-recheck) the trajectories of this tick from the lower-id drones, in id order.
    That is the order launch/evaluation/inprocess.py uses too."""

    def __init__(
        self,
        bus: Bus,
        planner: Planner,
        agent_id: int,
        sim_time: bool,
        wait_s: float,
        stop: threading.Event | None = None,
        on_heard: Callable[[int, int], None] | None = None,
        superseded: Callable[[int], bool] | None = None,
    ) -> None:
        self.planner, self.agent_id, self.sim_time, self.wait_s = planner, agent_id, sim_time, wait_s
        self.stop = stop or threading.Event()
        # Whether the world has already sent a newer scan than `tick`: a wait for that tick is over.
        self.superseded = superseded or (lambda tick: False)
        self._on_heard = on_heard or (lambda sender, tick: None)  # the node's staleness clock
        self.timeouts = 0
        self._delivered: dict[int, int] = {}  # sender -> newest tick delivered
        if sim_time:
            self.obstacles = bus.mailbox("obstacles", keys.WORLD_OBSTACLES)
            # Every sender's last few trajectories by tick, not only the newest: a fast lower-id drone's
            # tick-t plan may arrive before this drone's infer(t), which must still see its t-1 plan.
            self._history: dict[int, dict[int, dict]] = {}
            self._cond = threading.Condition()
            bus.subscribe("traj", keys.ALL_TRAJS, self._store_traj)
        else:
            bus.subscribe("obstacles", keys.WORLD_OBSTACLES, lambda key, msg: planner.observe_obstacles(msg))
            bus.subscribe("traj", keys.ALL_TRAJS, self._on_traj)

    def _on_traj(self, key: str, msg: dict) -> None:
        sender = keys.parse_agent_id(key)
        if sender != self.agent_id:
            self._on_heard(sender, int(msg["tick"]))
            self.planner.observe_trajectory(sender, msg)

    def _store_traj(self, key: str, msg: dict) -> None:
        sender = keys.parse_agent_id(key)
        if sender == self.agent_id:
            return
        self._on_heard(sender, int(msg["tick"]))
        with self._cond:
            by_tick = self._history.setdefault(sender, {})
            by_tick[int(msg["tick"])] = msg
            for old in [t for t in by_tick if t < msg["tick"] - 4]:
                del by_tick[old]
            self._cond.notify_all()

    def _deliver(self, pick: Callable[[int, dict[int, dict]], int | None]) -> None:
        """For each sender in id order, deliver its message of the tick `pick` chooses, if newer than
        what the planner already has."""
        with self._cond:
            picked = [
                (sender, by_tick, pick(sender, by_tick)) for sender, by_tick in sorted(self._history.items())
            ]
            chosen = [(sender, by_tick[t]) for sender, by_tick, t in picked if t is not None]
        for sender, msg in chosen:
            if msg["tick"] > self._delivered.get(sender, -1):
                self.planner.observe_trajectory(sender, msg)
                self._delivered[sender] = msg["tick"]

    def before_infer(self, tick: int) -> None:
        if not self.sim_time:
            return
        key = keys.WORLD_OBSTACLES
        deadline = time.monotonic() + self.wait_s
        # Short waits, so that a stop (the world is gone) ends this one at once.
        while not self.obstacles.wait(lambda latest: key in latest and latest[key]["tick"] >= tick, 0.05):
            if self.stop.is_set():
                return
            if time.monotonic() > deadline:
                self.timeouts += 1
                break
        if (msg := self.obstacles.get(key)) is not None:
            self.planner.observe_obstacles(msg)
        self._deliver(lambda sender, by_tick: max((t for t in by_tick if t < tick), default=None))

    def before_project(self, tick: int, expected: Callable[[], set[int]]) -> None:
        """`expected()`: the peers to wait for, asked again as the wait goes on (a peer that turns
        stale or leaves meanwhile is waited for no longer)."""
        if not self.sim_time:
            return
        deadline = time.monotonic() + self.wait_s
        with self._cond:
            while True:
                lower = {j for j in expected() if j < self.agent_id}
                if all(tick in self._history.get(j, {}) for j in lower):
                    break
                if self.stop.is_set():
                    return
                if time.monotonic() > deadline or self.superseded(tick):
                    self.timeouts += 1
                    break
                self._cond.wait(timeout=0.05)
        self._deliver(lambda sender, by_tick: tick if sender < self.agent_id and tick in by_tick else None)


class AgentNode:
    def __init__(self, config: NodeConfig, planner: Planner, bus: Bus) -> None:
        self.config = config
        self.planner = planner
        self.bus = bus
        self.stats = AgentStats()
        self._started = time.monotonic()
        self.stop = threading.Event()
        self.table = NeighbourTable()
        self._lock = threading.Lock()
        self._last_tick = -1
        me = config.agent_id
        # The world's token was seen and then went: set from a Zenoh thread, ends run().
        self.world_gone = threading.Event()
        self.world_gone_at: float | None = None  # time.monotonic() when it was noticed
        self._world_seen = False
        self._world_left_at: float | None = None  # its token went (monotonic s); None while present
        self._lapse_seen = False  # scans came after the token went (counted once per departure)
        # Staleness (peers whose messages this agent consumes): when each was last heard (monotonic s),
        # and the peers now out of the graph with why.
        self._heard: dict[int, float] = {}
        self._heard_tick: dict[int, int] = {}  # the newest tick each peer's messages claimed
        self._dropped: dict[int, str] = {}
        self.privileged: PrivilegedFeed | None = None
        self._tracks_peers = planner.uses_layers or planner.privileged
        self._scan_key = keys.scan(me)
        self.scans = bus.mailbox("scan", self._scan_key)
        self.slots = (
            PlanSlots(config.plan_slot_dir, config.plan_slots, me)
            if config.plan_slots and config.plan_slot_dir is not None
            else None
        )
        bus.declare_presence(keys.presence(me))
        # Sim time: which peers the world asked at each tick (from its poses), so a neighbour that
        # finished (reached, collided) is not waited for.
        self._flying_by_tick: dict[int, set[int]] = {}
        self.routes: LayerRoutes | None = None
        if planner.uses_layers and config.routes is not None:
            self.routes = LayerRoutes(bus, me, self._on_layer, config.routes)
        elif planner.uses_layers:
            bus.subscribe("layer", keys.ALL_LAYERS, self._on_layer)
        # Every planner watches presence: the world's token (its death stops this agent) and the
        # peers' (a dead peer leaves the graph).
        bus.watch_presence(keys.ALL_PRESENCE, on_join=self._on_join, on_leave=self._on_leave)
        if planner.privileged:
            self.privileged = PrivilegedFeed(
                bus,
                planner,
                me,
                config.sim_time,
                config.neighbour_wait_s,
                self.stop,
                self._on_heard,
                self._superseded,
            )
        # Sim time: which peers the world asked, and where they were, at each tick (from its poses);
        # layer routes follow the poses in real time too.
        self._positions_by_tick: dict[int, dict[int, np.ndarray]] = {}
        hears_peers = planner.uses_layers or self.privileged is not None
        if self.routes is not None or (config.sim_time and hears_peers):
            bus.subscribe("poses", keys.WORLD_POSES, self._on_poses)

    # Zenoh callbacks: store only.
    def _on_layer(self, key: str, msg: dict) -> None:
        sender, layer = keys.parse_layer(key)
        if sender != self.config.agent_id:
            self._on_heard(sender, int(msg["tick"]))
            self.table.update(sender, layer, msg["tick"], msg["position"], msg["features"])

    def _on_heard(self, sender: int, tick: int) -> None:
        with self._lock:
            reason = self._dropped.get(sender)
            if reason == "presence":
                return  # a message still in flight from a peer whose token went: it rejoins by presence
            self._heard[sender] = time.monotonic()
            self._heard_tick[sender] = max(tick, self._heard_tick.get(sender, -1))
            if reason == "stale":
                del self._dropped[sender]
                self._peer_event(sender, "rejoined", "message")

    def _peer_event(self, peer: int, event: str, reason: str) -> None:
        """Log a graph change (under self._lock)."""
        self.stats.peer_events.append(
            {"peer": peer, "event": event, "reason": reason, "wall": time.time(), "tick": self._last_tick}
        )

    def _on_poses(self, key: str, msg: dict) -> None:
        tick = int(msg["tick"])
        if self.routes is not None:
            self.routes.follow(tick, msg["ids"], msg["positions"])
        if not self.config.sim_time:
            return  # the per-tick tables below only serve sim time's waits
        flying = {int(i) for i, status in zip(msg["ids"], msg["statuses"], strict=True) if status == "flying"}
        positions = {int(i): p for i, p in zip(msg["ids"], msg["positions"], strict=True)}
        with self._lock:
            self._flying_by_tick[tick] = flying
            self._positions_by_tick[tick] = positions
            for old in [t for t in self._flying_by_tick if t < tick - 8]:
                del self._flying_by_tick[old]
                self._positions_by_tick.pop(old, None)

    def _on_join(self, key: str) -> None:
        if key == keys.WORLD_PRESENCE:
            with self._lock:
                self._world_seen = True
                self._world_left_at = None  # back (after a lapse): present again
            return
        try:
            peer = keys.parse_agent_id(key)
        except ValueError:
            return  # another non-agent process
        if peer == self.config.agent_id:
            return
        with self._lock:
            self._heard.setdefault(peer, time.monotonic())  # silence counts from when it appeared
            if self._dropped.get(peer) == "presence":
                del self._dropped[peer]
                self._peer_event(peer, "rejoined", "presence")

    def _on_leave(self, key: str) -> None:
        if key == keys.WORLD_PRESENCE:
            with self._lock:
                if not self._world_seen or self._world_left_at is not None:
                    return
                self._world_left_at = time.monotonic()
                self._lapse_seen = False
            self._arm_world_check(self.scans.updates)
            return
        try:
            peer = keys.parse_agent_id(key)
        except ValueError:
            return  # another non-agent process
        if peer == self.config.agent_id:
            return  # its own token, withdrawn as its Bus closes
        self.table.remove(peer)
        with self._lock:
            self._heard.pop(peer, None)
            self._heard_tick.pop(peer, None)
            if self._dropped.get(peer) != "presence":
                self._dropped[peer] = "presence"
                self._peer_event(peer, "dropped", "presence")

    def stale_peers(self, needed_tick: int) -> set[int]:
        """Peers (of planners that hear peers) that owe a message of `needed_tick` and have been silent
        for longer than the staleness bound. A peer that already sent it is not stale however long it
        has been quiet since: in lockstep it cannot send more before the world's next tick. Each newly
        stale peer is dropped from the graph here (its stored messages forgotten, logged)."""
        if not self._tracks_peers:
            return set()
        now = time.monotonic()
        bound = self.config.stale_after_s
        # With layer routes (the start-up wildcard gone) an agent hears only the peers it routes: an
        # unrouted peer's silence is the routing's doing, and a peer's silence counts from its route's
        # declaration at the earliest.
        routed = None if self.routes is None or self.routes.wildcard_up else self.routes.routed_since()
        with self._lock:
            newly = [
                p
                for p, t in self._heard.items()
                if (routed is None or p in routed)
                and now - (t if routed is None else max(t, routed[p])) > bound
                and self._heard_tick.get(p, -1) < needed_tick
                and p not in self._dropped
            ]
            for p in newly:
                self._dropped[p] = "stale"
                self._peer_event(p, "dropped", "stale")
            stale = {p for p, reason in self._dropped.items() if reason == "stale"}
        for p in newly:
            self.table.remove(p)
        return stale

    def _superseded(self, tick: int) -> bool:
        """The world already sent a scan newer than `tick` (it gave up waiting for this tick's answer,
        e.g. a message was lost): waiting longer for this tick's neighbours helps no one."""
        msg = self.scans.get(keys.scan(self.config.agent_id))
        return msg is not None and msg["tick"] > tick

    def _alive_peers(self) -> set[int]:
        return keys.agent_ids(self.bus.alive()) - {self.config.agent_id}

    def _expected_peers(self, tick: int) -> set[int]:
        """Live, not stale peers the world asked at `tick` (all of them if its poses of that tick are
        missing)."""
        with self._lock:
            asked = self._flying_by_tick.get(tick)
        alive = self._alive_peers() - self.stale_peers(tick)
        return alive if asked is None else alive & asked

    def _awaited_peers(self, tick: int, position: np.ndarray) -> set[int]:
        """The peers whose layer messages of tick-1 planning `tick` waits for: every expected peer, or,
        with layer routes, those of them the world placed within R (plus a little slack) of this
        drone's position at `tick`: the only ones the aggregation can use, and all of them routed."""
        expected = self._expected_peers(tick - 1) - {self.config.agent_id}
        if self.routes is None:
            return expected
        with self._lock:
            where = self._positions_by_tick.get(tick - 1)
        if where is None:  # no poses of that tick: every routed peer
            return expected & self.routes.routed()
        within = self.planner.config.sensing_range + AWAIT_SLACK_M
        return {j for j in expected if j in where and np.linalg.norm(where[j] - position) <= within}

    def _wait_for_neighbours(self, tick: int, position: np.ndarray) -> None:
        """Sim time: hold planning until the layer messages of tick-1 are in from every live peer the
        world asked at tick-1 that can be this drone's neighbour (or the deadline passes), so the
        unit-delay aggregation, and hence the run, is deterministic."""
        if tick == 0:
            return
        started = time.monotonic()
        deadline = started + self.config.neighbour_wait_s
        me = self.config.agent_id
        stale_before = self.stale_peers(tick - 1)
        missing: set[int] = set()
        awaited: set[int] = set()  # every peer this wait was for at some point
        while time.monotonic() < deadline and not self.stop.is_set() and not self._superseded(tick):
            heard = self.table.neighbours(me, np.zeros(3), np.inf, tick)  # every sender, any distance
            now_awaited = self._awaited_peers(tick, position)
            awaited |= now_awaited
            missing = now_awaited - heard.keys()
            if not missing:
                turned_stale = (self.stale_peers(tick - 1) - stale_before) & awaited
                if turned_stale:
                    # It ended because a peer turned stale while waited for: a wait without it all the
                    # same (later ticks no longer wait for that peer).
                    self._wait_missed(tick, turned_stale, started)
                return
            time.sleep(0.0005)
        self._wait_missed(tick, missing, started)

    def _wait_missed(self, tick: int, missing: set[int], started: float) -> None:
        self.stats.neighbour_wait_timeouts += 1
        if len(self.stats.neighbour_wait_misses) < MISSES_KEPT:
            self.stats.neighbour_wait_misses.append(
                {"tick": tick, "missing": sorted(missing), "waited_s": round(time.monotonic() - started, 3)}
            )

    def step(self, msg: dict) -> None:
        scan = ScanInput.from_message(msg)
        me = self.config.agent_id
        started, started_cpu = time.perf_counter(), time.thread_time()
        if self.planner.uses_layers and self.config.sim_time:
            self._wait_for_neighbours(scan.tick, scan.position)
        self.stale_peers(scan.tick - 1)  # real time too: a silent peer leaves the graph (logged)
        if self.stop.is_set():
            return  # stopping (the world is gone, or a signal): no plan for a tick nobody will fly
        neighbours = {}
        if self.planner.uses_layers:
            heard = self.table.neighbours(me, scan.position, self.planner.config.sensing_range, scan.tick)
            neighbours = {sender: messages.features for sender, messages in heard.items()}
        self.stats.neighbours_heard += len(neighbours)
        if self.privileged is not None:
            self.privileged.before_infer(scan.tick)
        inference = self.planner.infer(scan, neighbours)
        if inference.outgoing is not None:
            for k, features in enumerate(inference.outgoing, start=1):
                self.bus.publish(
                    "layer",
                    keys.layer(me, k),
                    {"tick": scan.tick, "position": scan.position, "features": features},
                )
        if self.privileged is not None:
            self.privileged.before_project(scan.tick, lambda: self._expected_peers(scan.tick))
            self.stats.privileged_wait_timeouts = self.privileged.timeouts
        plan = self.planner.project(scan, inference)
        elapsed_ms = (time.perf_counter() - started) * 1e3
        t0, control_points, duration = wire_commit(plan, scan, self.planner.config.horizon)
        self.bus.publish(
            "traj",
            keys.traj(me),
            {
                "tick": scan.tick,
                "t0": t0,
                "duration": duration,
                "control_points": control_points,
                "status": plan.status.value,
                "plan_ms": elapsed_ms,
            },
        )
        self.stats.record(plan, elapsed_ms, (time.thread_time() - started_cpu) * 1e3)

    def _confirm_world_gone(self, scans_then: int) -> None:
        """A timer's check, world_gone_confirm_s after the world's token went (or after the last check):
        no scan since `scans_then` (the scan mailbox's count then) and still no token: the world is gone.
        Scans still coming: the token lapsed (a starved session missed its lease); look again later."""
        with self._lock:
            absent = self._world_left_at is not None
        if not absent or self.stop.is_set():
            return
        scans_now = self.scans.updates
        if scans_now == scans_then:
            self.world_gone_at = self._world_left_at
            self.world_gone.set()
            self.stop.set()
            return
        if not self._lapse_seen:
            self._lapse_seen = True
            self.stats.world_token_lapses += 1
            log.warning("agent %d: the world's token went but its scans still come", self.config.agent_id)
        self._arm_world_check(scans_now)

    def _arm_world_check(self, scans_then: int) -> None:
        timer = threading.Timer(self.config.world_gone_confirm_s, self._confirm_world_gone, (scans_then,))
        timer.daemon = True
        timer.start()

    def _has_new_scan(self, latest: Mapping[str, dict]) -> bool:
        msg = latest.get(self._scan_key)
        return msg is not None and msg["tick"] > self._last_tick

    def run(self) -> None:
        me = self._scan_key
        while not self.stop.is_set():
            if not self.scans.wait(self._has_new_scan, 0.2):
                continue
            with self._plan_slot():
                # Taken once the slot is held: a scan that came during the wait supersedes the one before.
                msg = self.scans.get(me)
                if msg["tick"] > self._last_tick + 1 and self._last_tick >= 0:
                    self.stats.skipped_scans += msg["tick"] - self._last_tick - 1
                self._last_tick = msg["tick"]
                self.step(msg)

    @contextmanager
    def _plan_slot(self) -> Iterator[None]:
        if self.slots is None:
            yield
            return
        with self.slots.held() as waited_ms:
            self.stats.slot_wait_ms.append(waited_ms)
            self.stats.slot_bypasses = self.slots.bypasses
            yield

    def write_stats(self) -> None:
        if self.config.stats_path is None:
            return
        doc = {
            "agent": self.config.agent_id,
            "pid": os.getpid(),
            "planner": self.planner.name,
            **self.stats.summary(),
            "messages": self.bus.stats.as_dict(),
            # Deliveries per second = messages.received / wall_s, CPU share = cpu_s / wall_s (this process,
            # all its threads): the scaling benchmark's figures (launch/realtime_bench.py).
            "wall_s": time.monotonic() - self._started,
            "cpu_s": time.process_time(),
            "layer_routes": None
            if self.routes is None
            else {"declared": self.routes.declared, "released": self.routes.released},
        }
        path = self.config.stats_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True))
        os.replace(tmp, path)


def run_agent(config: NodeConfig, planner: Planner, zenoh: ZenohOptions) -> int:
    """Run until SIGTERM/SIGINT or the world's departure; returns the process exit code (0 for both)."""
    with Bus(zenoh, name=f"agent-{config.agent_id}") as bus:
        node = AgentNode(config, planner, bus)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: node.stop.set())
        log.info("agent %d up (planner %s)", config.agent_id, planner.name)
        try:
            node.run()
        finally:
            if node.world_gone.is_set():
                node.stats.exit_reason = "world_gone"
                log.warning("agent %d: the world's presence is gone: stopping", config.agent_id)
            node.write_stats()
    return 0
