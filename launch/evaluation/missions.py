"""Missions flown in process (world/inprocess.py: the sim-time runtime's tick order, no Zenoh, fast) over
seeds: the planner each drone flies, one mission's report line, and `evaluate`, the sweep behind
launch/evaluate.py, training's checks and the study."""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agent.corridor import CorridorConfig
from agent.expert.config import ExpertConfig
from agent.planners import make_planner
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput
from agent.planners.expert import ExpertPlanner
from agent.projection import Projector
from agent.trajectory import control_points_from_q
from launch.evaluation.progress import progress_bar, progress_line
from world.inprocess import run_inprocess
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


class ExpertThroughProjection:
    """The ladder's first rung: the expert's label (its q from the current state, what the network
    is trained to output) sent down the learned planner's output path, the eq. (1) projection with
    the limits only. If this does not fly, no imitation of the labels can."""

    name = "expert-projected"
    uses_layers = False
    privileged = True

    def __init__(self, expert: ExpertPlanner) -> None:
        self.expert = expert
        self.config = expert.config
        self.projector = Projector(expert.config.spline, expert.config.limits, warm_start=False)

    @property
    def reads_scan(self) -> bool:
        return self.expert.reads_scan

    def observe_obstacles(self, msg: Any) -> None:
        self.expert.observe_obstacles(msg)

    def observe_trajectory(self, sender: int, msg: Any) -> None:
        self.expert.observe_trajectory(sender, msg)

    def infer(self, scan: ScanInput, neighbours: Any) -> Inference:
        return self.expert.infer(scan, neighbours)

    def project(self, scan: ScanInput, inference: Inference) -> Plan:
        label = self.expert.project(scan, inference)
        projection = self.projector.project(label.q, scan.velocity, scan.acceleration)
        self.expert.adopt(scan, control_points_from_q(projection.q) + scan.position[None, :])
        return Plan(projection.q, projection.status, label.timings)


def planner_for(
    planner: str,
    config: DroneConfig,
    budget_s: float | None,
    expert_config: ExpertConfig | None,
    checkpoint: str | None,
    constraint_row: bool,
    corridor: CorridorConfig | None,
    goal_source: str | None,
    agent_id: int,
    guide_every: int = 1,
    qp: str = "proxqp",
    gnn_layers: str = "torch",
    narrow_passages: bool = False,
) -> Any:
    """The planner `planner` names for drone `agent_id`, as the evaluation flies it (cold QP solves, as
    the sim-time runtime: runs repeat per seed). guide_every after agent_id: the study binds the
    arguments before it positionally."""
    if planner == "expert":
        return ExpertPlanner(config, agent_id, budget_s=budget_s, expert_config=expert_config)
    if planner == ExpertThroughProjection.name:
        return ExpertThroughProjection(ExpertPlanner(config, agent_id, expert_config=expert_config))
    return make_planner(
        planner,
        config,
        checkpoint=checkpoint,
        warm_start=False,
        agent_id=agent_id,
        constraint_row=constraint_row,
        corridor=corridor,
        goal_source=goal_source,
        guide_every=guide_every,  # the phase staggers by agent_id (make_planner)
        qp=qp,
        gnn_layers=gnn_layers,
        narrow_passages=narrow_passages,
    )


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
    n_agents: int | None = None,
    budget_s: float | None = None,
    timeout_s: float | None = None,
    out_dir: Path | None = None,
    expert_config: ExpertConfig | None = None,
    quiet: bool = False,
    planner: str = "expert",
    checkpoint: str | None = None,
    workers: int = 1,
    constraint_row: bool = True,
    corridor: CorridorConfig | None = None,
    goal_source: str | None = None,
    density: float | None = None,
    guide_every: int = 1,
    qp: str = "proxqp",
    gnn_layers: str = "torch",
    narrow_passages: bool = False,
) -> dict[str, Any]:
    """Run every seed; returns {'scenario', 'planner', 'budget_s', 'seeds': [...], 'summary': {...}}.
    `density`: the world generator's obstacle density instead of the file's; `guide_every`: direct and
    learned search the scan guide's route on one tick in K (make_planner); `qp`: direct's and learned's
    projection solver ("proxqp" or "daqp", agent/projection_daqp.py); `gnn_layers`: learned's GNN layers
    ("torch" or "numpy", agent/policy/numpy_layers.py); `narrow_passages`: direct's and learned's guide
    falls back on the corridor's bare clearance where no route keeps its standoff (make_planner).
    Raises ValueError / FileNotFoundError before any flight for an unknown planner, a missing or
    mismatched checkpoint, a density the scenario's generator has no such setting for, or a guide_every
    below 1."""
    if int(guide_every) < 1:
        raise ValueError(f"--guide-every must be >= 1 (ticks per route search), got {guide_every}")
    scenario = load_scenario(scenario_path)
    if timeout_s is not None:
        scenario = dataclasses.replace(scenario, timeout_s=float(timeout_s))
    if density is not None:
        scenario = with_density(scenario, density)
    config = DroneConfig.from_scenario(scenario)
    make = functools.partial(
        planner_for,
        planner,
        config,
        budget_s,
        expert_config,
        checkpoint,
        constraint_row,
        corridor,
        goal_source,
        guide_every=int(guide_every),
        qp=qp,
        gnn_layers=gnn_layers,
        narrow_passages=narrow_passages,
    )
    make(0)  # fail here, not mid-sweep; run_inprocess calls make(agent_id) per drone
    jobs = [(scenario, n_agents, seed, make, out_dir) for seed in seeds]
    rows = []
    with progress_bar(len(jobs), f"{scenario.name} {planner}", "seed", quiet) as bar:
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
        "planner": planner,
        "corridor": None if corridor is None else dataclasses.asdict(corridor),
        "goal_source": goal_source,
        "guide_every": int(guide_every),
        "qp": qp,
        "gnn_layers": gnn_layers,
        "narrow_passages": bool(narrow_passages),
        "density": None if density is None else float(density),
        "n_agents": n_agents,
        "budget_s": budget_s,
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
