"""The world's process: the adapter between comms (Zenoh) and the world core (world/sim.py).

Each tick it publishes every flying drone's scan on swarm/<id>/scan, takes the trajectories that
came back on swarm/<id>/traj, advances the physics and publishes clock, poses and events on
swarm/world/**. Sim time: lockstep, waiting (up to a wall-clock deadline) for each live agent's
answer to the current tick, so a seed gives the same result file run after run. Real time: the
tick follows the wall clock and agents answer when they can.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from comms import keys
from comms.bus import Bus
from comms.messages import ClockMode
from world.pacing import PaceConfig, Pacer
from world.sim import Event, World, result_to_json, write_result

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldNodeConfig:
    sim_time: bool = False
    planner: str = "unknown"  # for the result file
    tick_deadline_s: float = 10.0  # sim time: longest wall-clock wait for one tick's trajectories
    startup_timeout_s: float = 60.0  # longest wait for every agent's presence before tick 0
    result_path: Path | None = None
    pace: PaceConfig = PaceConfig()  # real time: the clock's pace (world/pacing.py)


@dataclass
class AgentLink:
    """What the world knows of one agent's messages."""

    asked: int = 0  # scans published to it
    answered: int = 0  # trajectories for the tick they were asked
    late: int = 0  # trajectories older than the tick being flown, or missing at the deadline
    plan_ms: list[float] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    last_tick: int = -1
    # Real time: per trajectory taken, how many ticks older than the one being flown its scan was
    # (0: answered in time) -> how many trajectories.
    ages: dict[int, int] = field(default_factory=dict)


class WorldNode:
    def __init__(self, world: World, bus: Bus, config: WorldNodeConfig) -> None:
        self.world = world
        self.bus = bus
        self.config = config
        self.stop = threading.Event()
        self.links = [AgentLink() for _ in range(world.n_agents)]
        self.scans_published = 0
        self.scan_round_ms: list[float] = []  # wall ms of each LiDAR round (all flying drones)
        self.pacer = Pacer(config.pace)
        self._left: set[int] = set()  # agents whose presence vanished (set from a Zenoh thread)
        self._killed_notices: set[int] = set()
        self._lock = threading.Lock()
        self._clock_mode = ClockMode.SIMTIME if config.sim_time else ClockMode.REALTIME
        self.trajs = bus.mailbox("traj", keys.ALL_TRAJS)
        bus.declare_presence(keys.WORLD_PRESENCE)
        bus.watch_presence(keys.ALL_PRESENCE, on_join=lambda key: None, on_leave=self._on_leave)
        bus.subscribe("event", keys.LAUNCH_KILLS, self._on_kill_notice)

    # Zenoh callbacks: store only.
    def _on_leave(self, key: str) -> None:
        try:
            agent = keys.parse_agent_id(key)
        except ValueError:
            return
        with self._lock:
            self._left.add(agent)

    def _on_kill_notice(self, key: str, msg: dict) -> None:
        with self._lock:
            self._killed_notices.add(int(msg["agent"]))

    def _alive_agents(self) -> set[int]:
        return keys.agent_ids(self.bus.alive())

    def wait_for_agents(self) -> set[int]:
        """Block until every agent's presence token is seen (or the startup timeout); returns those seen."""
        deadline = time.monotonic() + self.config.startup_timeout_s
        expected = set(self.world.possible_agents)
        while time.monotonic() < deadline and not self.stop.is_set():
            alive = self._alive_agents()
            if expected <= alive:
                return alive
            time.sleep(0.02)
        alive = self._alive_agents()
        log.warning(
            "started without agents %s (not up after %.0f s)",
            sorted(expected - alive),
            self.config.startup_timeout_s,
        )
        return alive

    def _handle_departures(self) -> list[Event]:
        with self._lock:
            left, notices = set(self._left), set(self._killed_notices)
        events = []
        for agent in sorted(left | notices):
            # A kill announced by the launcher is a kill; a token that vanished unannounced is a loss.
            event = self.world.kill(agent, "killed" if agent in notices else "lost")
            if event is not None:
                events.append(event)
        return events

    def _publish_obstacles(self) -> None:
        # Privileged ground truth for the expert: exact shapes and motion (the learned planner never
        # subscribes to it).
        self.bus.publish("obstacles", keys.WORLD_OBSTACLES, self.world.obstacle_snapshot())

    def _publish_scans(self) -> int:
        """Cast and send every flying drone's scan; returns how many were sent."""
        w = self.world
        sent = 0
        start = time.perf_counter()
        # Each scan is sent as soon as it is cast, while the next are cast: in real time an agent's
        # window to answer runs from its scan's arrival to the next tick, so the first drones of a
        # round start planning up to a round earlier (a round of 16 took 8-11 ms p50 of the 67 ms
        # tick beside 16 learned agents), and their work spreads over the round instead of starting
        # at once. scan_round_ms: the round with its sends, from the first ray to the last scan sent.
        for i, points in w.scans_each(w.flying()):
            s = w.state(i)
            self.bus.publish(
                "scan",
                keys.scan(i),
                {
                    "tick": w.tick,
                    "t": w.t,
                    "points": points,
                    "position": s.position,
                    "velocity": s.velocity,
                    "acceleration": s.acceleration,
                    "quaternion": s.quaternion,
                    "goal": s.goal,
                },
            )
            self.scans_published += 1
            self.links[i].asked += 1
            sent += 1
        self.scan_round_ms.append((time.perf_counter() - start) * 1e3)
        return sent

    def _take_trajectories(self, tick: int) -> int:
        """Commit every trajectory newer than the last one taken from its agent. One answering an
        older scan than this tick's is late: flown in real time, dropped in sim time. Returns how many
        answered this tick's scan (in time)."""
        in_time = 0
        for key, msg in self.trajs.latest().items():
            agent = keys.parse_agent_id(key)
            if not 0 <= agent < self.world.n_agents:
                continue
            link = self.links[agent]
            if msg["tick"] <= link.last_tick:
                continue
            link.last_tick = msg["tick"]
            if msg["tick"] < tick:
                link.late += 1
                if self.config.sim_time:
                    continue
            else:
                link.answered += 1
                in_time += 1
            link.ages[tick - msg["tick"]] = link.ages.get(tick - msg["tick"], 0) + 1
            link.plan_ms.append(float(msg["plan_ms"]))
            link.statuses[msg["status"]] = link.statuses.get(msg["status"], 0) + 1
            try:
                self.world.commit(agent, float(msg["t0"]), msg["control_points"], float(msg["duration"]))
            except ValueError as err:  # validated by the codec already; keep flying the previous plan
                log.warning("agent %d: trajectory rejected: %s", agent, err)
        return in_time

    def _wait_for_answers(self) -> None:
        """Sim time: until each flying, present agent has answered this tick, or the deadline."""
        tick = self.world.tick
        deadline = time.monotonic() + self.config.tick_deadline_s

        def answered(latest: dict) -> bool:
            if self.stop.is_set():
                return True
            with self._lock:
                gone = self._left | self._killed_notices
            for i in self.world.flying():
                if i in gone:
                    continue
                msg = latest.get(keys.traj(i))
                if msg is None or msg["tick"] < tick:
                    return False
            return True

        while not self.trajs.wait(answered, timeout=0.25):
            if time.monotonic() > deadline:
                log.warning("tick %d: deadline passed without every trajectory", tick)
                break

    def _publish_world(self, events: list[Event]) -> None:
        w = self.world
        for ev in events:
            self.bus.publish(
                "event",
                keys.WORLD_EVENTS,
                {
                    "tick": ev.tick,
                    "t": ev.t,
                    "kind": str(ev.kind),
                    "agent": ev.agent,
                    "partner": ev.partner or "",
                    "detail": ev.detail,
                },
            )
        poses = w.poses()
        self.bus.publish("clock", keys.WORLD_CLOCK, {"tick": w.tick, "t": w.t, "mode": self._clock_mode})
        states = [w.state(i) for i in w.possible_agents]
        self.bus.publish(
            "poses",
            keys.WORLD_POSES,
            {
                "tick": w.tick,
                "t": w.t,
                "ids": np.arange(w.n_agents, dtype=np.int64),
                "positions": poses["agent_positions"],
                "velocities": np.array([s.velocity for s in states]),
                "statuses": poses["agent_status"],
            },
        )

    def run(self) -> dict:
        """Fly the mission to the end; returns the result document (also written and published)."""
        self.wait_for_agents()
        w = self.world
        start_wall = time.monotonic()
        next_wall = start_wall  # real time: when the tick being flown ends on the wall clock
        self._publish_world([])
        while not self.stop.is_set() and not w.done():
            events = self._handle_departures()
            tick = w.tick
            self._publish_obstacles()
            asked = self._publish_scans()
            if self.config.sim_time:
                self._wait_for_answers()
            else:
                next_wall += self.pacer.tick_wall_s(w.tick_dt)
                time.sleep(max(0.0, next_wall - time.monotonic()))
            in_time = self._take_trajectories(tick)
            if not self.config.sim_time:
                pace = self.pacer.observe(tick, asked, in_time)
                if pace is not None:
                    log.info("tick %d: real-time factor now %.3g", tick, pace)
            events += w.advance()
            self._publish_world(events)
        result = self.result(wall_s=time.monotonic() - start_wall)
        if self.config.result_path is not None:
            write_result(self.config.result_path, result)
        self.bus.publish("result", keys.WORLD_RESULT, {"json": result_to_json(result)})
        return result

    def result(self, wall_s: float) -> dict:
        """The world's part of the result file. In sim time everything outside `measurements` is a
        function of the scenario and seed alone; `measurements` holds wall-clock figures (planning
        latency, message counts, wall time), which no two runs share."""
        plan_ms = np.concatenate(
            [np.asarray(link.plan_ms, dtype=float) for link in self.links] + [np.zeros(0)]
        )
        latency = _percentiles(plan_ms)
        answers = {
            str(i): {
                "asked": link.asked,
                "answered": link.answered,
                "late": link.late,
                "statuses": dict(sorted(link.statuses.items())),
            }
            for i, link in enumerate(self.links)
        }
        extra = {
            "planner": self.config.planner,
            "mode": "sim_time" if self.config.sim_time else "real_time",
            "answers": answers,
            "completed": self.world.done(),  # False when stopped before the mission ended (Ctrl-C)
            # The world's history (collisions, breaches, arrivals, kills, losses, timeouts, hangs and
            # resumptions) in order; launch/swarm.py merges the faults it injected into it (result
            # "timeline").
            "events": [ev.to_dict() for ev in self.world.events],
            "measurements": {
                "plan_ms": latency,
                "plan_ms_p50_per_agent": {
                    str(i): float(np.median(link.plan_ms)) if link.plan_ms else None
                    for i, link in enumerate(self.links)
                },
                "messages": {"world": self.bus.stats.as_dict(), "scans_published": self.scans_published},
                "lidar_round_ms": _percentiles(self.scan_round_ms),
                "commit_age_ticks": _ages(self.links),
                "wall_s": wall_s,
                "real_time_factor": None if self.config.sim_time else self._real_time_factor(wall_s),
                "cpu_s": time.process_time(),  # the world process's, all threads, since it started
            },
        }
        return self.world.result(extra)

    def _real_time_factor(self, wall_s: float) -> dict:
        """The pace asked for and achieved: sim seconds flown per wall second over the whole run (the
        first tick's wait for the agents excluded), the pace at the end and, under auto, each change."""
        return {
            "setting": self.config.pace.label(),
            "achieved": self.world.t / wall_s if wall_s > 0 else None,
            "final": self.pacer.pace,
            "changes": list(self.pacer.changes),
        }


def _ages(links: list[AgentLink]) -> dict | None:
    """The ages of the trajectories taken, over all agents: {"mean", "counts": {age: how many}}, where
    age is how many ticks older than the tick being flown a trajectory's scan was (0: in time); None
    when none was taken."""
    counts: dict[int, int] = {}
    for link in links:
        for age, n in link.ages.items():
            counts[age] = counts.get(age, 0) + n
    total = sum(counts.values())
    if not total:
        return None
    mean = sum(age * n for age, n in counts.items()) / total
    return {"mean": mean, "counts": {str(age): counts[age] for age in sorted(counts)}}


def _percentiles(values: list[float] | np.ndarray) -> dict[str, float] | None:
    """p50 / p90 / p99 / max of wall-clock figures, None when there are none."""
    values = np.asarray(values, dtype=float)
    if not values.size:
        return None
    return {f"p{q}": float(np.percentile(values, q)) for q in (50, 90, 99)} | {"max": float(values.max())}
