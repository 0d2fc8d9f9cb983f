"""What a run prints: the live progress line (which also follows the sim time the faults are due at,
and keeps what the world said should it die before its result) and the closing summary of result.json."""

from __future__ import annotations

import os
import statistics
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from comms import keys
from comms.bus import Bus


class Progress:
    """Follows swarm/world/** to print a live line, to know the sim time for the faults, and to keep
    what the world said (its events, its last clock and poses) should it die before its result."""

    def __init__(self, bus: Bus) -> None:
        self.clock = bus.mailbox("clock", keys.WORLD_CLOCK)
        self.poses = bus.mailbox("poses", keys.WORLD_POSES)
        self.result_seen = threading.Event()
        self.events: list[dict] = []  # the world's events as they were published
        self._paces: list[tuple[float, float]] = []  # (wall s, sim s) at each line, for the live pace
        bus.subscribe("result", keys.WORLD_RESULT, lambda key, msg: self.result_seen.set())
        bus.subscribe("event", keys.WORLD_EVENTS, lambda key, msg: self.events.append(dict(msg)))

    def sim_time(self) -> float | None:
        msg = self.clock.get(keys.WORLD_CLOCK)
        return None if msg is None else float(msg["t"])

    def tick(self) -> int | None:
        msg = self.clock.get(keys.WORLD_CLOCK)
        return None if msg is None else int(msg["tick"])

    def line(self) -> str:
        clock, poses = self.clock.get(keys.WORLD_CLOCK), self.poses.get(keys.WORLD_POSES)
        if clock is None or poses is None:
            return "waiting for the world..."
        statuses = list(poses["statuses"])
        count = {s: statuses.count(s) for s in set(statuses)}
        return (
            f"tick {clock['tick']:5d}  t={clock['t']:6.2f}s  flying {count.get('flying', 0):3d}  "
            f"reached {count.get('reached', 0):3d}  collided {count.get('collided', 0):3d}  "
            f"killed/lost {count.get('killed', 0) + count.get('lost', 0):3d}{self._pace(float(clock['t']))}"
        )

    def _pace(self, t: float) -> str:
        """The clock's pace over the last few seconds of wall time (sim s per wall s), as text."""
        now = time.monotonic()
        self._paces = [p for p in self._paces if now - p[0] <= 3.0] + [(now, t)]
        (w0, t0), (w1, t1) = self._paces[0], self._paces[-1]
        return f"  pace {(t1 - t0) / (w1 - w0):4.2f}x" if w1 - w0 >= 1.0 else ""


# Real time: below these answered-in-time fractions the summary says the agents fell behind.
BEHIND_MIN, BEHIND_MEAN = 0.97, 0.99


def headroom_line(result: dict, worst: float, mean: float) -> str:
    """How much of the machine the run's processes used, and whether the agents kept up with real time."""
    m = result["measurements"]
    agents = [a for a in m.get("agents", {}).values() if a.get("cpu_s") and a.get("wall_s")]
    agents_cpu = sum(a["cpu_s"] / a["wall_s"] for a in agents)
    world_cpu = m["cpu_s"] / m["wall_s"] if m.get("cpu_s") and m.get("wall_s") else 0.0
    used = (
        f"CPU: {len(agents)} agents {agents_cpu:.1f} cores, the world {world_cpu:.1f},"
        f" of the machine's {os.cpu_count() or 1}"
    )
    rtf = m.get("real_time_factor") or {}
    achieved = rtf.get("achieved")
    clock = "real time" if rtf.get("setting", "1") == "1" else f"the clock (--rtf {rtf['setting']})"
    pace = f"; the clock ran at {achieved:.2f}x real time" if achieved else ""
    if worst < BEHIND_MIN or mean < BEHIND_MEAN:
        return (
            f"swarm: the agents FELL BEHIND {clock} (answered in time min {worst:.0%}, mean {mean:.0%}"
            f"{pace}); {used}: --rtf auto, fewer drones, --sim-time, or a bigger machine"
        )
    return f"swarm: {clock} kept (answered in time min {worst:.0%}, mean {mean:.0%}{pace}); {used}"


def age_line(ages: dict) -> str:
    """How old the flown trajectories were (world/node.py's commit_age_ticks): what a drone flies."""
    counts = {int(age): n for age, n in ages["counts"].items()}
    total = sum(counts.values())
    within_one = sum(n for age, n in counts.items() if age <= 1) / total
    return (
        f"swarm: the world took {total} trajectories, their scans {ages['mean']:.2f} ticks older than the"
        f" tick flown on average (0: in time); {within_one:.0%} at most one tick old"
    )


def print_summary(result: dict, path: Path) -> None:
    agents = result["agents"]
    reached = sum(a["reached"] for a in agents)
    collided = sum(a["collided"] for a in agents)
    travel = "n/a" if result["mean_travel_time_s"] is None else f"{result['mean_travel_time_s']:.2f}s"
    print(
        f"swarm: {'SUCCESS' if result['success'] else 'FAILURE'}: {reached}/{len(agents)} reached, "
        f"{collided} collided, t_end {result['t_end']:.2f}s, mean travel time {travel}"
    )
    answers = result.get("answers", {})
    if answers:
        fractions = [a["answered"] / max(1, a["asked"]) for a in answers.values()]
        worst, mean = min(fractions), sum(fractions) / len(fractions)
        print(f"swarm: scan ticks answered in time per agent: min {worst:.0%}, mean {mean:.0%}")
        if result.get("mode") == "real_time":
            print(headroom_line(result, worst, mean))
            ages = result["measurements"].get("commit_age_ticks")
            if ages:
                print(age_line(ages))
    latency = result["measurements"].get("plan_ms")
    agent_stats = result["measurements"].get("agents", {}).values()
    if latency:
        # From taking the scan to sending the trajectory; with plan slots the wait for one comes before.
        waits = [a["slot_wait_ms"]["p50"] for a in agent_stats if "slot_wait_ms" in a]
        slots = ""
        if waits:
            slots = f"; before it, the wait for a plan slot: p50 {statistics.median(waits):.2f} ms"
        print(f"swarm: planning latency p50 {latency['p50']:.2f} ms, p99 {latency['p99']:.2f} ms{slots}")
    cpu = [a["plan_cpu_ms"]["mean"] for a in agent_stats if "plan_cpu_ms" in a]
    if cpu:
        # Beside the latency: a plan's own CPU; the difference is the wait for a core.
        stages = stage_cpu_means(agent_stats)
        split = ", ".join(f"{stage} {ms:.2f}" for stage, ms in stages.items())
        print(
            f"swarm: planning CPU per plan, mean over agents {sum(cpu) / len(cpu):.2f} ms"
            + (f" ({split})" if split else "")
        )
    lidar = result["measurements"].get("lidar_round_ms")
    if lidar:
        print(f"swarm: world LiDAR round p50 {lidar['p50']:.2f} ms, p99 {lidar['p99']:.2f} ms")
    recording = result["measurements"].get("recording")
    if recording:
        print(
            f"swarm: recorded {recording['messages']} messages ({recording['bytes'] / 1e6:.1f} MB) in "
            f"{path.parent / recording['file']}"
        )
    print(f"swarm: result {path}")


def stage_cpu_means(agent_stats: Iterable[dict]) -> dict[str, float]:
    """Per plan stage (the agents' stage_cpu_ms: guide, features, pointnet, layers, corridor, qp for
    the learned planner), its CPU per plan averaged over the agents that report it."""
    per_stage: dict[str, list[float]] = {}
    for stats in agent_stats:
        for stage, ms in stats.get("stage_cpu_ms", {}).items():
            per_stage.setdefault(stage, []).append(ms)
    return {stage: sum(values) / len(values) for stage, values in per_stage.items()}
