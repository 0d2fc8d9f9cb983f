"""Benchmark of the expert's replanning latency: 8 drones in the paper's training forest (10% density,
half dynamic) flown in process for a short while, every replan (infer + check-recheck) timed on one
thread, with the time spent in each stage: `launch/bench.py --only expert`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent.planners.base import DroneConfig
from agent.planners.expert import ExpertPlanner
from launch.evaluation.inprocess import run_inprocess
from launch.paths import ROOT
from world.scenarios import expand, load_scenario

FOREST = ROOT / "scenarios" / "forest-d10-n8.yaml"


def bench_expert(ticks: int = 45, seed: int = 0, budget_s: float | None = None) -> dict[str, Any]:
    """Replan latency (ms) of 8 expert drones over the first `ticks` ticks (3 s at 15 Hz) of the
    forest-d10-n8 mission `seed`: p50 / p90 / p99 / max of whole replans, the search's and the
    check's share, and the plan statuses."""
    scenario = load_scenario(FOREST)
    drone = DroneConfig.from_scenario(scenario)
    planners: list[ExpertPlanner] = []
    search_ms: list[float] = []

    def make(i: int) -> ExpertPlanner:
        planner = ExpertPlanner(drone, i, budget_s=budget_s)
        planners.append(planner)
        return planner

    def record(world: Any) -> None:
        for p in planners:
            if "search_ms" in p.last_stats:
                search_ms.append(p.last_stats["search_ms"])

    start = time.perf_counter()
    result = run_inprocess(expand(scenario, seed=seed), make, max_ticks=ticks, progress=record)
    plan = result["measurements"]["plan_ms"]
    return {
        "replan_ms": {k: plan[k] for k in ("p50", "p90", "p99", "max")},
        "search_ms_p50": float(np.median(search_ms)) if search_ms else None,
        "replans": plan["n"],
        "statuses": result["measurements"]["plan_statuses"],
        "agents": result["n_agents"],
        "obstacles": result["n_obstacles"],
        "density": result["density"],
        "ticks": ticks,
        "budget_s": budget_s,
        "wall_s": time.perf_counter() - start,
    }
