"""What a run leaves: result.json (the world's result merged with the processes, the agents' own
stats, the hosts, the faults injected and the one timeline; rebuilt from what the launcher saw when the
world was killed) and the recording's `run` metadata."""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from comms.faults import ORIGIN_FLAG, FaultConfig
from launch.processes import ProcessGroup
from launch.run.config import ROOT, RunConfig
from launch.run.faults import RunFaults, Sourced
from launch.run.remote import LOCAL_HOST
from launch.run.summary import print_summary
from launch.run.supervise import Outcome
from world.sim import RESULT_SCHEMA_VERSION, write_result


def partial_result(config: RunConfig, outcome: Outcome) -> dict:
    """The result of a run whose world was killed (--kill-world): what the launcher saw of
    swarm/world/** until then (the last poses' statuses, the events), in the result file's shape."""
    scenario, expanded = config.scenario, config.expanded
    n = expanded.n_agents
    poses, clock, events = outcome.last_poses, outcome.last_clock, outcome.world_events
    statuses = [str(x) for x in poses["statuses"]] if poses is not None else ["flying"] * n
    reached_t = {e["agent"]: e["t"] for e in events if e["kind"] == "reached"}
    killed = {
        e["agent"]: {"reason": e["kind"], "t": e["t"]} for e in events if e["kind"] in ("killed", "lost")
    }
    collisions: dict[int, list[dict]] = {}
    for e in events:
        if e["kind"] == "collision":
            collisions.setdefault(e["agent"], []).append(
                {"t": e["t"], "with": e["partner"], "detail": e["detail"]}
            )
    agents = [
        {
            "id": i,
            "status": statuses[i],
            "reached": statuses[i] == "reached",
            "travel_time_s": reached_t.get(i),
            "collided": bool(collisions.get(i)),
            "collisions": collisions.get(i, []),
            "margin_breaches": sum(1 for e in events if e["kind"] == "breach" and e["agent"] == i),
            "killed": killed.get(i),
        }
        for i in range(n)
    ]
    reached = [a["travel_time_s"] for a in agents if a["reached"] and a["travel_time_s"] is not None]
    return {
        "schema_version": RESULT_SCHEMA_VERSION,
        "scenario": scenario.name,
        "seed": expanded.seed,
        "planner": config.planner.planner,
        "dynamics": scenario.dynamics,
        "n_agents": n,
        "success": False,
        "t_end": float(clock["t"]) if clock is not None else 0.0,
        "ticks": int(clock["tick"]) if clock is not None else 0,
        "timeout_s": scenario.timeout_s,
        "status_counts": dict(Counter(statuses)),
        "mean_travel_time_s": sum(reached) / len(reached) if reached else None,
        "agents": agents,
        "mode": "sim_time" if config.sim_time else "real_time",
        "answers": {},
        "completed": False,
        "partial": "the world was killed (--kill-world): what the launcher saw of swarm/world/** until then",
        "events": [dict(e) for e in events],
        "measurements": {},
    }


def partition_faults(
    faults: FaultConfig, t_end: float, sources: list[Sourced] | None = None
) -> list[dict[str, Any]]:
    """Each partition that took effect before the run ended, and its end if that came too: at their
    scheduled times, since receivers apply them by the tick each message claims. `sources`: each
    partition's (label, origin), default the flag."""
    out: list[dict[str, Any]] = []
    hz = faults.tick_hz or 1.0
    sources = sources or [("--partition", ORIGIN_FLAG)] * len(faults.partitions)
    for p, (label, origin) in zip(faults.partitions, sources, strict=True):
        common = {
            "agent": None,
            "groups": [sorted(g) for g in p.groups],
            "detail": f"{label} {p.to_text()}",
            "origin": origin,
        }
        if p.start_s <= t_end + 1e-9:
            tick = math.ceil(p.start_s * hz - 1e-9)
            out.append(
                {"kind": "partition", "t": p.start_s, "tick": tick, **common, "duration_s": p.duration_s}
            )
        if p.end_s <= t_end + 1e-9:
            out.append({"kind": "heal", "t": p.end_s, "tick": math.ceil(p.end_s * hz - 1e-9), **common})
    return out


def timeline(world_events: list[dict], faults: list[dict]) -> list[dict]:
    """The run's one history: the faults injected and the world's events, by sim time (a fault
    before the world's events of the same time: cause before effect)."""
    tagged = [{"source": "faults", **f} for f in faults] + [{"source": "world", **e} for e in world_events]
    return sorted(tagged, key=lambda e: math.inf if e.get("t") is None else e["t"])


def finish(
    run_dir: Path,
    group: ProcessGroup,
    interrupted: bool,
    aborted: bool = False,
    recording: dict | None = None,
    secured: bool = False,
    faults: FaultConfig | None = None,
    outcome: Outcome | None = None,
    partial: Callable[[], dict] | None = None,
    hosts: dict[str, dict] | None = None,
    run_faults: RunFaults | None = None,
) -> int:
    """Merge the world's result with the processes, the agents' own stats and the faults injected into
    result.json. Exit code: 0 for a run that went to its end (or to the world's kill, when asked), 1
    if aborted or the world failed, 130 on Ctrl-C (whatever result the world wrote is kept in every
    case)."""
    faults = faults or FaultConfig()
    outcome = outcome or Outcome()
    world_result = run_dir / "world_result.json"
    world_killed = outcome.world_killed is not None and not world_result.exists()
    if world_killed and partial is not None:
        write_result(world_result, partial())
    if not world_result.exists():
        reason = "interrupted" if interrupted else f"the world exited with {group.exit_codes().get('world')}"
        print(f"swarm: no result ({reason}); logs in {run_dir / 'logs'}", file=sys.stderr)
        tail = (run_dir / "logs" / "world.log").read_text(errors="replace").splitlines()[-15:]
        if tail:
            print("\n".join("  world.log: " + line for line in tail), file=sys.stderr)
        return 130 if interrupted else 1
    result = json.loads(world_result.read_text())
    agent_stats = {}
    for path in sorted((run_dir / "agents").glob("*.json")):
        agent_stats[path.stem] = json.loads(path.read_text())
    result["processes"] = {
        name: {"pid": c.pid, "exit_code": c.exit_code, "killed_on_purpose": c.killed_on_purpose}
        for name, c in group.children.items()
    }
    result["measurements"]["agents"] = agent_stats
    # Which host ran each agent (several hosts: launch/host.py); a remote agent's own stats stay on its
    # host (its host_result.json).
    if hosts is not None:
        result["hosts"] = hosts
        where = {k: name for name, h in hosts.items() for k in h["agents"]}
        for agent in result.get("agents", []):
            agent["host"] = where.get(agent["id"], LOCAL_HOST)
    # How the processes were connected (comms/security.py): secured runs are clients behind the ACL.
    result["zenoh"] = {"secured": secured, "mode": "client" if secured else "peer"}
    if recording is not None:
        result["measurements"]["recording"] = recording
    # The faults asked for (comms/faults.py); what they did is in each process's messages counters.
    result["measurements"]["faults"] = faults.as_dict()
    if run_faults is not None:  # where each setting came from: the scenario's faults: block or a flag
        result["measurements"]["faults"]["origins"] = dict(run_faults.origins)
    # The faults injected (process faults as they happened, partitions as scheduled), and with the
    # world's events the run's one timeline.
    sources = run_faults.partitions if run_faults is not None else None
    injected = sorted(
        outcome.faults + partition_faults(faults, result["t_end"], sources),
        key=lambda f: math.inf if f.get("t") is None else f["t"],
    )
    result["faults"] = injected
    result["timeline"] = timeline(result.get("events", []), injected)
    write_result(run_dir / "result.json", result)
    world_result.unlink()
    print_summary(result, run_dir / "result.json")
    if world_killed:
        print("swarm: the world was killed on purpose (--kill-world): partial result written")
    if aborted or interrupted:
        print(
            f"swarm: the run was {'aborted' if aborted else 'interrupted'} before its end; "
            "partial result kept"
        )
        return 1 if aborted else 130
    return 0


def scenario_file_label(path: str) -> str:
    """A scenario file as a recording names it: relative to the project when inside it (the recording
    then opens on any checkout), else as given."""
    resolved = Path(path).resolve()
    return str(resolved.relative_to(ROOT)) if resolved.is_relative_to(ROOT) else str(path)


def run_metadata(config: RunConfig) -> dict:
    """What a recording says about its run (its `run` metadata record): enough for launch/plot.py."""
    scenario, expanded, faults = config.scenario, config.expanded, config.faults
    return {
        "scenario": scenario.name,
        "seed": expanded.seed,
        "n_agents": expanded.n_agents,
        "planner": config.planner.planner,
        "mode": "sim_time" if config.sim_time else "real_time",
        "radius": float(scenario.limits.radius),
        "sensing_range": float(scenario.sensing.range),
        "scenario_file": scenario_file_label(config.scenario_file),
        "kills": [{"agent": k.agent, "at_s": k.at_s} for k, _, _ in faults.kills],
        "stops": [{"agent": s.agent, "at_s": s.at_s, "duration_s": s.duration_s} for s, _, _ in faults.stops],
        "kill_world_s": None if faults.kill_world is None else faults.kill_world[0],
        "faults": faults.network.as_dict(),
        "argv": list(config.argv),
    }
