"""Missions flown in process (launch/evaluation/inprocess.py: the sim-time runtime's tick order, no
Zenoh, fast) over
seeds: one mission's report line, and `evaluate`, the sweep behind launch/evaluate.py and training's
checks (each drone's planner is its PlannerSettings' build, in sim time)."""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agent.planners.base import DroneConfig
from agent.planners.settings import PlannerSettings
from launch.evaluation.inprocess import run_inprocess
from launch.evaluation.progress import progress_bar, progress_line
from world.scenarios import Scenario, expand, load_scenario
from world.sim import write_result


def seed_summary(result: dict[str, Any]) -> dict[str, Any]:
    """The per-seed line of the report, from a World result."""
    agents = result["agents"]
    plan = result["measurements"]["plan_ms"]
    return {
        "seed": result["seed"],
        "success": result["success"],
        "reached": sum(a["reached"] for a in agents),
        "n_agents": result["n_agents"],
        "collisions": sum(len(a["collisions"]) for a in agents),
        "collided_with": [c["with"] for a in agents for c in a["collisions"]],
        "breaches": sum(a["margin_breaches"] for a in agents),
        "travel_times_s": [a["travel_time_s"] for a in agents],
        "mean_travel_time_s": result["mean_travel_time_s"],
        "min_distance_obstacles_m": min((a["min_distance_obstacles_m"] or np.inf) for a in agents),
        "min_distance_agents_m": min((a["min_distance_agents_m"] or np.inf) for a in agents),
        "replan_ms_p50": plan["p50"],
        "replan_ms_p99": plan["p99"],
        "plan_statuses": result["measurements"]["plan_statuses"],
        "t_end": result["t_end"],
        "wall_s": result["measurements"]["wall_s"],
    }


def collision_kinds(collided_with: list[str], obstacles: list[Any]) -> dict[str, int]:
    """Collisions by what was hit: a static obstacle, a dynamic (moving) one, or another drone."""
    kinds = {"static": 0, "dynamic": 0, "agent": 0}
    for partner in collided_with:
        kind, _, index = partner.partition(":")
        if kind == "obstacle":
            kinds["dynamic" if obstacles[int(index)].is_dynamic else "static"] += 1
        else:
            kinds["agent"] += 1
    return kinds


def fly_seed(job: tuple) -> dict[str, Any]:
    scenario, n_agents, seed, make, out_dir = job
    expanded = expand(scenario, n_agents=n_agents, seed=seed)
    result = run_inprocess(expanded, make)
    if out_dir is not None:
        write_result(out_dir / f"{scenario.name}-seed{seed}.json", result)
    row = seed_summary(result)
    row["collision_kinds"] = collision_kinds(row["collided_with"], list(expanded.obstacles))
    return row


def print_seed(row: dict[str, Any], bar: tqdm) -> None:
    times = [t for t in row["travel_times_s"] if t is not None]
    progress_line(
        bar,
        f"seed {row['seed']}: {'SUCCESS' if row['success'] else 'FAIL'}"
        f" reached {row['reached']}/{row['n_agents']}"
        f" collisions {row['collisions']} {row['collision_kinds']} breaches {row['breaches']}"
        f" travel {np.mean(times) if times else float('nan'):.2f} s"
        f" replan p50 {row['replan_ms_p50']:.1f} p99 {row['replan_ms_p99']:.1f} ms"
        f" statuses {row['plan_statuses']} wall {row['wall_s']:.0f} s",
    )
    bar.update()


def evaluate(
    scenario_path: str,
    seeds: list[int],
    settings: PlannerSettings,
    n_agents: int | None = None,
    timeout_s: float | None = None,
    out_dir: Path | None = None,
    quiet: bool = False,
    workers: int = 1,
    density: float | None = None,
) -> dict[str, Any]:
    """Fly every seed with `settings`' planner (agent/planners/settings.py resolves them, in sim time:
    cold QP solves, so runs repeat per seed); returns {'scenario', 'planner', 'budget_s', 'seeds':
    [...], 'summary': {...}} and the settings that shape the flight. `density`: the world generator's
    obstacle density instead of the file's. Raises ValueError / FileNotFoundError before any flight for
    a missing or mismatched checkpoint, or a density the scenario's generator has no such setting for."""
    scenario = load_scenario(scenario_path)
    if timeout_s is not None:
        scenario = dataclasses.replace(scenario, timeout_s=float(timeout_s))
    if density is not None:
        scenario = with_density(scenario, density)
    config = DroneConfig.from_scenario(scenario)
    make = functools.partial(settings.build, config, sim_time=True)  # make(agent_id), per drone
    make(0)  # fail here, not mid-sweep; run_inprocess calls make(agent_id) per drone
    jobs = [(scenario, n_agents, seed, make, out_dir) for seed in seeds]
    rows = []
    with progress_bar(len(jobs), f"{scenario.name} {settings.planner}", "seed", quiet) as bar:
        if workers > 1 and len(seeds) > 1:
            # Spawned, not forked: a fork of a process whose torch has started its thread pools can hang.
            with multiprocessing.get_context("spawn").Pool(min(workers, len(seeds))) as pool:
                for row in pool.imap(fly_seed, jobs):
                    rows.append(row)
                    if not quiet:
                        print_seed(row, bar)
        else:
            for job in jobs:
                rows.append(fly_seed(job))
                if not quiet:
                    print_seed(rows[-1], bar)
    reached_times = [t for r in rows for t in r["travel_times_s"] if t is not None]
    summary = {
        "missions": len(rows),
        "successes": sum(r["success"] for r in rows),
        "success_rate": sum(r["success"] for r in rows) / len(rows),
        "reached": sum(r["reached"] for r in rows),
        "drones": sum(r["n_agents"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "collision_missions": sum(r["collisions"] > 0 for r in rows),
        "collision_kinds": {
            kind: sum(r["collision_kinds"][kind] for r in rows) for kind in ("static", "dynamic", "agent")
        },
        "mean_travel_time_s": float(np.mean(reached_times)) if reached_times else None,
        "std_travel_time_s": float(np.std(reached_times)) if reached_times else None,
        "replan_ms_p50_median": float(np.median([r["replan_ms_p50"] for r in rows])),
        "replan_ms_p99_max": float(max(r["replan_ms_p99"] for r in rows)),
    }
    return {
        "scenario": scenario.name,
        "planner": settings.planner,
        "corridor": None if settings.corridor is None else dataclasses.asdict(settings.corridor),
        "goal_source": settings.goal_source,
        "guide_every": settings.guide_every,
        "qp": settings.qp,
        "gnn_layers": settings.gnn_layers,
        "narrow_passages": settings.narrow_passages,
        "density": None if density is None else float(density),
        "n_agents": n_agents,
        "budget_s": settings.budget_s,
        "seeds": rows,
        "summary": summary,
    }


def with_density(scenario: Scenario, density: float) -> Scenario:
    """The scenario with its world generator's obstacle density set (forest, corridor). ValueError
    for a generator without one or a density outside (0, 1)."""
    config = scenario.world.config
    if not hasattr(config, "density"):
        raise ValueError(f"--density: {scenario.name}'s {scenario.world.generator!r} generator has none")
    if not (math.isfinite(density) and 0 < density < 1):
        raise ValueError(f"--density must be a fraction in (0, 1), got {density}")
    world = dataclasses.replace(scenario.world, config=dataclasses.replace(config, density=float(density)))
    return dataclasses.replace(scenario, world=world)
