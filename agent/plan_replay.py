"""A recorded flight replayed through fresh planners: what one plan costs, stage by stage, on the inputs
a real swarm gave its agents, and a check that the replay plans what the swarm flew.

The recording (comms/recording.py, `swarm.py` writes `run.mcap` by default) holds every drone's scans,
the layer messages the drones exchanged and the trajectories they sent. A flight recorded in sim time is
the one to replay: there each agent planned every tick it was asked, on exactly its neighbours' layer
messages of the tick before (the unit delay, waited for), so a replay that feeds each planner the same
scans and the same messages must send the same trajectories, bit for bit after the wire's rounding.
A real-time recording replays too, but its agents planned on whatever messages had come, which the
recording cannot tell: its outputs are not checked.

Each agent is replayed in turn in this process (one planner at a time, on one thread where the caller
pins it), so the figures are a plan's own CPU, free of the other agents' contention.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.planners.base import Planner, ScanInput, wire_commit
from comms import keys
from comms.neighbours import NeighbourTable
from comms.recording import iter_messages


@dataclass
class RecordedFlight:
    """What a recording holds of the planning: per agent, its scans and its trajectories by tick; per
    tick, the layer messages sent for it (sender, layer k, message)."""

    scans: dict[int, dict[int, dict]] = field(default_factory=lambda: defaultdict(dict))
    trajectories: dict[int, dict[int, dict]] = field(default_factory=lambda: defaultdict(dict))
    layers: dict[int, list[tuple[int, int, dict]]] = field(default_factory=lambda: defaultdict(list))

    @property
    def agents(self) -> list[int]:
        return sorted(self.scans)


def read_flight(path: str | Path) -> RecordedFlight:
    """The scans, layer messages and trajectories of a recording (RecordingError if unreadable)."""
    flight = RecordedFlight()
    for m in iter_messages(path, kinds={"scan", "layer", "traj"}):
        msg = m.decode()
        agent = keys.parse_agent_id(m.key)
        if m.kind == "scan":
            flight.scans[agent][int(msg["tick"])] = msg
        elif m.kind == "traj":
            # The first answer to a tick is the one the world took.
            flight.trajectories[agent].setdefault(int(msg["tick"]), msg)
        else:
            flight.layers[int(msg["tick"])].append((agent, keys.parse_layer(m.key)[1], msg))
    return flight


@dataclass
class ReplayReport:
    plans: int
    checked: int  # plans compared with a recorded trajectory
    identical: int  # of those, the same control points and status
    plan_cpu_ms: list[float]  # per plan, this thread's CPU for infer + project
    stage_cpu_ms: dict[str, list[float]]  # per stage the planner reports (its cpu_* timings)
    first_difference: dict[str, Any] | None  # the first plan that differed: agent, tick, largest gap

    def summary(self) -> dict[str, Any]:
        def stats(values: list[float]) -> dict[str, float]:
            v = np.asarray(values, float)
            return {"p50": float(np.median(v)), "mean": float(v.mean()), "p90": float(np.percentile(v, 90))}

        return {
            "plans": self.plans,
            "checked": self.checked,
            "identical": self.identical,
            "plan_cpu_ms": stats(self.plan_cpu_ms) if self.plan_cpu_ms else None,
            "stage_cpu_ms": {k: stats(v) for k, v in sorted(self.stage_cpu_ms.items())},
            "first_difference": self.first_difference,
        }


def replay(
    flight: RecordedFlight,
    make_planner: Callable[[int], Planner],
    check: bool = True,
    agents: Iterable[int] | None = None,
    max_plans: int | None = None,
) -> ReplayReport:
    """Plan again every tick each agent answered in the recording, with a fresh planner per agent
    (`make_planner(agent_id)`) fed its scans and its neighbours' recorded layer messages of the tick
    before; with `check`, compare each plan with the trajectory the agent sent. `max_plans`: stop
    each agent after that many (a quicker figure)."""
    report = ReplayReport(0, 0, 0, [], defaultdict(list), None)
    for agent in flight.agents if agents is None else agents:
        planner = make_planner(agent)
        table = NeighbourTable()
        answered = sorted(flight.trajectories.get(agent, {}))
        fed: set[int] = set()
        for count, tick in enumerate(answered):
            if max_plans is not None and count >= max_plans:
                break
            scan_msg = flight.scans[agent].get(tick)
            if scan_msg is None:
                continue
            for t in range(max(0, tick - 2), tick):  # the history the table keeps covers the unit delay
                if t in fed:
                    continue
                fed.add(t)
                for sender, layer, msg in flight.layers.get(t, ()):
                    table.update(sender, layer, int(msg["tick"]), msg["position"], msg["features"])
            scan = ScanInput.from_message(scan_msg)
            neighbours = {}
            if planner.uses_layers:
                heard = table.neighbours(agent, scan.position, planner.config.sensing_range, tick)
                neighbours = {s: m.features for s, m in heard.items()}
            started = time.thread_time()
            inference = planner.infer(scan, neighbours)
            plan = planner.project(scan, inference)
            report.plan_cpu_ms.append((time.thread_time() - started) * 1e3)
            report.plans += 1
            for key, ms in plan.timings.items():
                if key.startswith("cpu_"):
                    report.stage_cpu_ms[key.removeprefix("cpu_")].append(ms)
            if not check:
                continue
            sent = flight.trajectories[agent][tick]
            _, mine, _ = wire_commit(plan, scan, planner.config.horizon)
            theirs = np.asarray(sent["control_points"], float)
            report.checked += 1
            if np.array_equal(mine, theirs) and plan.status.value == sent["status"]:
                report.identical += 1
            elif report.first_difference is None:
                report.first_difference = {
                    "agent": agent,
                    "tick": tick,
                    "max_gap_m": float(np.abs(mine - theirs).max()),
                    "status": [plan.status.value, sent["status"]],
                }
    return report
