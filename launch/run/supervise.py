"""Supervision of a run: follow the world until it exits (or Ctrl-C), and inject the process faults at
their sim times: SIGKILL and SIGSTOP/SIGCONT of agents (a remote agent's host carries them out, told on
swarm/launch/kills and swarm/launch/stops), and the world's SIGKILL with the measured exits after it."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from comms import keys
from comms.bus import Bus
from comms.faults import ORIGIN_FLAG
from launch.processes import ProcessGroup
from launch.run.config import RunConfig
from launch.run.faults import RunFaults
from launch.run.summary import Progress

# After --kill-world: every agent exits by itself within this bound (agent/node.py: its watch of the
# world's token stops it). Measured: docs/faults.md.
WORLD_LOSS_EXIT_BOUND_S = 2.0
# How long the launcher waits for them (and so measures) before stopping the stragglers itself.
WORLD_LOSS_EXIT_WAIT_S = 10.0


@dataclass
class Outcome:
    """What supervise() saw: whether the run was aborted, the faults it injected (in order), and, if it
    killed the world, that fault's entry and what the world had said until then."""

    aborted: bool = False
    faults: list[dict[str, Any]] = field(default_factory=list)
    world_killed: dict[str, Any] | None = None
    world_events: list[dict] = field(default_factory=list)
    last_clock: dict | None = None
    last_poses: dict | None = None


@dataclass(frozen=True)
class _Action:
    at_s: float
    kind: str  # "kill" | "stop" | "kill_world"
    agent: int | None = None
    duration_s: float = 0.0
    detail: str = ""  # the flag, or the scenario's faults: key, that asked for it
    origin: str = ORIGIN_FLAG


def _schedule(run_faults: RunFaults) -> list[_Action]:
    """The process faults of the run in the order they are due."""
    actions = [_Action(k.at_s, "kill", k.agent, detail=lb, origin=o) for k, lb, o in run_faults.kills]
    actions += [_Action(s.at_s, "stop", s.agent, s.duration_s, lb, o) for s, lb, o in run_faults.stops]
    if run_faults.kill_world is not None:
        at_s, label, origin = run_faults.kill_world
        actions.append(_Action(at_s, "kill_world", detail=label, origin=origin))
    return sorted(actions, key=lambda a: a.at_s)  # stable: the order given breaks ties


def supervise(
    bus: Bus, group: ProcessGroup, world: Any, config: RunConfig, interrupted: threading.Event
) -> Outcome:
    """Follow the run until the world exits or Ctrl-C, injecting the process faults on the way."""
    progress = Progress(bus)
    outcome = Outcome()
    pending = _schedule(config.faults)
    # (time.monotonic() due, agent, label, origin, host) per SIGCONT; host None: this launcher's own agent,
    # else the remote host whose launcher sends it (launch/host.py), recorded here when it is due.
    resumes: list[tuple[float, int, str, str, str | None]] = []
    last_print = 0.0

    def record(kind: str, agent: int | None, **detail: Any) -> dict[str, Any]:
        # Process faults carry the wall clock (time.time()) too: what agents' stats are measured against.
        entry = {"kind": kind, "t": progress.sim_time(), "tick": progress.tick(), "agent": agent, **detail}
        entry["wall"] = time.time()
        outcome.faults.append(entry)
        who = "the world" if agent is None else f"agent {agent}"
        print(f"\nswarm: fault {kind} {who} at sim t={entry['t']:.2f}s ({detail.get('detail', '')})")
        return entry

    def resume(agent: int, label: str, origin: str, host: str | None, note: str = "") -> None:
        if host is None:
            group.resume(f"agent-{agent}")
            record("cont", agent, detail=f"{label}: SIGCONT{note}", origin=origin)
        else:
            # Its host resumes it on its own clock (and at its shutdown): its host_result.json says when.
            record("cont", agent, host=host, detail=f"{label}: SIGCONT by host {host}{note}", origin=origin)

    def resume_due(now: float) -> None:
        for entry in [r for r in resumes if r[0] <= now]:
            resumes.remove(entry)
            resume(*entry[1:])

    while world.alive() and not interrupted.is_set():
        t = progress.sim_time()
        if t is None:
            failed = [c for c in group.children.values() if c.name.startswith("agent-") and not c.alive()]
            if failed:
                # An agent that dies before the first tick would leave the world waiting for it.
                failed[0].wait(timeout_s=2.0)  # so that its exit code is known
                log_path = failed[0].log_path
                tail = log_path.read_text(errors="replace").strip().splitlines()[-5:] if log_path else []
                print(
                    f"swarm: {failed[0].name} exited with {failed[0].exit_code} before the run started:",
                    file=sys.stderr,
                )
                print("\n".join("  " + line for line in tail), file=sys.stderr)
                outcome.aborted = True
                return outcome
        resume_due(time.monotonic())
        while pending and t is not None and t >= pending[0].at_s:
            action = pending.pop(0)
            if action.kind == "kill_world":
                outcome.world_killed = record(
                    "kill_world", None, at_s=action.at_s, detail=action.detail, origin=action.origin
                )
                outcome.last_clock = progress.clock.get(keys.WORLD_CLOCK)
                outcome.last_poses = progress.poses.get(keys.WORLD_POSES)
                group.kill("world")
                outcome.world_killed["agents_exit_s"] = _wait_for_agents_to_exit(group, resume_due)
                outcome.world_killed["bound_s"] = WORLD_LOSS_EXIT_BOUND_S
                outcome.world_events = list(progress.events)
                return outcome
            name = f"agent-{action.agent}"
            host = next((h for h, ids in config.remote.items() if action.agent in ids), None)
            if host is not None:
                # Its host's launcher carries the fault out when it sees the notice (launch/host.py).
                if keys.presence(action.agent) not in bus.alive():
                    continue
                if action.kind == "stop":
                    # Recorded first: its `wall` is just before the notice, as a local stop's is just
                    # before the signal.
                    record(
                        "stop",
                        action.agent,
                        at_s=action.at_s,
                        duration_s=action.duration_s,
                        host=host,
                        detail=f"{action.detail}: SIGSTOP for {action.duration_s:g} s by host {host}",
                        origin=action.origin,
                    )
                    tick = progress.tick() or 0
                    announce_stop(bus, t, tick, action.agent, action.duration_s, action.detail)
                    due = time.monotonic() + action.duration_s
                    resumes.append((due, action.agent, action.detail, action.origin, host))
                    continue
                announce_kill(bus, t, action.agent, action.detail)
                detail = f"{action.detail}: SIGKILL by host {host}"
                record("kill", action.agent, at_s=action.at_s, host=host, detail=detail, origin=action.origin)
                continue
            if not group.children[name].alive():
                continue
            if action.kind == "kill":
                # Tell the world first, so it records a kill rather than a loss.
                announce_kill(bus, t, action.agent, action.detail)
                record(
                    "kill",
                    action.agent,
                    at_s=action.at_s,
                    detail=f"{action.detail}: SIGKILL",
                    origin=action.origin,
                )
                group.kill(name)
            elif action.kind == "stop":
                record(
                    "stop",
                    action.agent,
                    at_s=action.at_s,
                    duration_s=action.duration_s,
                    detail=f"{action.detail}: SIGSTOP for {action.duration_s:g} s",
                    origin=action.origin,
                )
                group.pause(name)
                resumes.append(
                    (time.monotonic() + action.duration_s, action.agent, action.detail, action.origin, None)
                )
        now = time.monotonic()
        if not config.quiet and now - last_print > 0.5:
            print("\r" + progress.line(), end="", flush=True)
            last_print = now
        time.sleep(0.02)
    # The run ended with agents still stopped: resume them, so that they stop cleanly (a remote host
    # resumes its own as its launcher shuts down).
    for _, agent, label, origin, host in resumes:
        resume(agent, label, origin, host, " (the run ended first)")
    if not config.quiet:
        print("\r" + progress.line())
    return outcome


def _wait_for_agents_to_exit(group: ProcessGroup, resume_due: Any) -> dict[str, float | None]:
    """After the world's SIGKILL: wall seconds until each live agent exited by itself (None: not within
    WORLD_LOSS_EXIT_WAIT_S; stop_all then stops it). Paused agents are resumed when due."""
    killed_at = time.monotonic()
    live = {c.name: c for c in group.children.values() if c.name.startswith("agent-") and c.alive()}
    exits: dict[str, float | None] = dict.fromkeys(live)
    while live and time.monotonic() - killed_at < WORLD_LOSS_EXIT_WAIT_S:
        now = time.monotonic()
        resume_due(now)
        for name in [n for n, c in live.items() if not c.alive()]:
            exits[name] = round(now - killed_at, 4)
            del live[name]
        time.sleep(0.005)
    slowest = max((v for v in exits.values() if v is not None), default=0.0)
    late = sorted(n for n, v in exits.items() if v is None or v > WORLD_LOSS_EXIT_BOUND_S)
    print(
        f"swarm: the world is dead: {len(exits) - len(live)}/{len(exits)} agents exited by themselves,"
        f" slowest after {slowest:.2f} s (bound {WORLD_LOSS_EXIT_BOUND_S:g} s)"
        + (f"; late or still running: {', '.join(late)}" if late else "")
    )
    return {name.removeprefix("agent-"): v for name, v in exits.items()}


def announce_kill(bus: Bus, t: float, agent: int, detail: str) -> None:
    """The kill notice on swarm/launch/kills: the world records a kill rather than a loss, and a remote
    agent's host (launch/host.py) carries the kill out."""
    bus.publish(
        "event",
        keys.LAUNCH_KILLS,
        {
            "tick": -1,
            "t": t,
            "kind": "killed",
            "agent": agent,
            "partner": "",
            "detail": f"launch/swarm.py {detail}",
        },
    )


def announce_stop(bus: Bus, t: float, tick: int, agent: int, duration_s: float, detail: str) -> None:
    """The stop notice on swarm/launch/stops: a remote agent's host (launch/host.py) SIGSTOPs it and
    SIGCONTs it duration_s wall seconds later (this launcher cannot signal a process on another host)."""
    bus.publish(
        "stop",
        keys.LAUNCH_STOPS,
        {
            "tick": tick,
            "t": t,
            "agent": agent,
            "duration_s": duration_s,
            "detail": f"launch/swarm.py {detail}",
        },
    )
