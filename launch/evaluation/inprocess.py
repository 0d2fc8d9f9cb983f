"""Fly a whole mission in one process, without Zenoh: the World core and one planner per drone, with
the sim-time semantics the Zenoh runtime uses, so sweeps are fast and deterministic per seed.

Per tick: (1) every flying agent's planner gets the obstacle snapshot (privileged planners) and, already
delivered, the trajectories the others committed at earlier ticks; (2) every flying agent runs `infer`
on that same information; (3) in agent-id order each runs `project`, having received the tick's
trajectories of the lower ids just before (each commit is delivered to all others at once), and the
world commits its plan; (4) the world advances one tick.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agent.planners.base import Plan, ScanInput, wire_commit
from world.scenarios import ExpandedScenario
from world.sim import World

Progress = Callable[[World], None]
# Called once a tick, after every commit and before the world advances: (world, the tick's scans,
# the tick's plans), both keyed by agent id (flying agents only).
TickObserver = Callable[[World, dict[int, ScanInput], dict[int, Plan]], None]


def _percentiles(ms: list[float]) -> dict[str, float]:
    if not ms:
        return {"p50": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    a = np.asarray(ms)
    return {
        "p50": float(np.percentile(a, 50)),
        "p90": float(np.percentile(a, 90)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": len(ms),
    }


def run_inprocess(
    expanded: ExpandedScenario,
    make_planner: Callable[[int], Any],
    max_ticks: int | None = None,
    lidar: bool | None = None,
    progress: Progress | None = None,
    on_tick: TickObserver | None = None,
) -> dict[str, Any]:
    """Fly `expanded` to the end (or `max_ticks`) with `make_planner(agent_id)` per drone; returns the
    World's result dict, with `planner`, `measurements` (replan latency percentiles in ms, per-status
    counts, wall time) merged in. `lidar`: scan the LiDAR for the planners (default: unless every
    planner is privileged and reads no points; a privileged planner gets an empty point set).
    `on_tick` sees each tick's scans and plans (the data set recorder)."""
    wall_start = time.perf_counter()
    world = World(expanded)
    horizon = expanded.scenario.limits.horizon
    planners = [make_planner(i) for i in world.possible_agents]
    if lidar is None:
        lidar = not all(p.privileged and not p.reads_scan for p in planners)
    statuses: dict[str, int] = {}
    plan_ms: list[float] = []
    layer_msgs: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # sender -> (position, (L, G) features)
    no_points = np.zeros((0, 3), np.float32)

    while not world.done() and (max_ticks is None or world.tick < max_ticks):
        flying = world.flying()
        snapshot = world.obstacle_snapshot()
        scans: dict[int, ScanInput] = {}
        # One LiDAR round for everyone, as the world process does (one scene sync, both cores).
        points = world.scans(flying) if lidar else dict.fromkeys(flying, no_points)
        for i in flying:
            s = world.state(i)
            scans[i] = ScanInput(
                tick=world.tick,
                t=world.t,
                points=points[i],
                position=s.position,
                velocity=s.velocity,
                acceleration=s.acceleration,
                quaternion=s.quaternion,
                goal=s.goal,
            )
            if hasattr(planners[i], "observe_obstacles"):
                planners[i].observe_obstacles(snapshot)

        # (2) everyone infers on the same information (unit delay for the learned planner's layers).
        inferences = {}
        started: dict[int, float] = {}
        infer_ms: dict[int, float] = {}
        new_layers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for i in flying:
            planner = planners[i]
            neighbours = {}
            if planner.uses_layers:
                radius = planner.config.sensing_range
                neighbours = {
                    j: feats
                    for j, (pos, feats) in sorted(layer_msgs.items())
                    if j != i and np.linalg.norm(pos - scans[i].position) <= radius
                }
            started[i] = time.perf_counter()
            inferences[i] = planner.infer(scans[i], neighbours)
            infer_ms[i] = (time.perf_counter() - started[i]) * 1e3
            if inferences[i].outgoing is not None:
                new_layers[i] = (scans[i].position.copy(), np.asarray(inferences[i].outgoing))
        layer_msgs.update(new_layers)

        # (3) check-recheck and commit, in id order; each commit reaches every other planner at once.
        plans: dict[int, Plan] = {}
        for i in flying:
            t_project = time.perf_counter()
            plan = plans[i] = planners[i].project(scans[i], inferences[i])
            plan_ms.append(infer_ms[i] + (time.perf_counter() - t_project) * 1e3)
            statuses[plan.status.value] = statuses.get(plan.status.value, 0) + 1
            t0, cp, duration = wire_commit(plan, scans[i], horizon)
            world.commit(i, t0, cp, duration)
            msg = {
                "tick": world.tick,
                "t0": t0,
                "duration": duration,
                "control_points": cp,
                "status": plan.status.value,
            }
            for j, other in enumerate(planners):
                if j != i and hasattr(other, "observe_trajectory"):
                    other.observe_trajectory(i, msg)

        if on_tick is not None:
            on_tick(world, scans, plans)
        world.advance()
        if progress is not None:
            progress(world)

    name = getattr(planners[0], "name", type(planners[0]).__name__) if planners else None
    return world.result(
        {
            "planner": name,
            "measurements": {
                "plan_ms": _percentiles(plan_ms),
                "plan_statuses": dict(sorted(statuses.items())),
                "wall_s": time.perf_counter() - wall_start,
                "runtime": "inprocess",
            },
        }
    )
