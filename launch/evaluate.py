"""`python launch/evaluate.py --scenario FILE --seeds 0-9 [--planner expert|learned|direct]
[--checkpoint PT] [--n 8] [--budget-s X] [--json]`: fly a planner (default the privileged expert) in
process (world/inprocess.py: the sim-time runtime's tick order, no Zenoh, fast) over seeds and
report, per seed, success, collisions, travel times and replan latency, then the success rate and the
mean travel time of the agents that reached their goals. A progress line per seed goes to stderr;
`--json` prints one JSON document.

`--protocol paper|quick --planners expert,direct,learned,... [--scenario FILE ...] --out DIR
[--checkpoint NAME=PT ...]` runs the paper's success-rate and travel-time study instead
(launch/study.py): a process pool, a missions CSV that a rerun resumes, a summary and two panels.
"""

from __future__ import annotations

if __package__ in (None, ""):  # run as a file: make the project importable without installing it
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse
import dataclasses
import functools
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from tqdm import tqdm

from agent.corridor import CorridorConfig, add_corridor_args, corridor_from_args
from agent.expert.config import GUIDANCE_SCOPES, ExpertConfig
from agent.planners import PLANNERS, make_planner
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput
from agent.planners.expert import ExpertPlanner
from agent.policy.config import GNN_LAYERS
from agent.projection import Projector
from agent.projection_daqp import QP_SOLVERS
from agent.scan_guide import GOAL_SOURCES
from agent.trajectory import control_points_from_q
from world.inprocess import run_inprocess
from world.scenarios import Scenario, ScenarioError, expand, load_scenario
from world.sim import write_result


def parse_seeds(text: str) -> list[int]:
    """'0-9', '3', '0,2,5-7' -> the seeds listed."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = part.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        elif part:
            seeds.append(int(part))
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return seeds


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


def _planner_for(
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
    # guide_every after agent_id: launch/study.py binds the arguments before it positionally.
    if planner == "expert":
        return ExpertPlanner(config, agent_id, budget_s=budget_s, expert_config=expert_config)
    if planner == ExpertThroughProjection.name:
        return ExpertThroughProjection(ExpertPlanner(config, agent_id, expert_config=expert_config))
    # Cold QP solves, as the sim-time runtime: runs repeat per seed.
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


def _fly_seed(job: tuple) -> dict[str, Any]:
    scenario, n_agents, seed, make, out_dir = job
    expanded = expand(scenario, n_agents=n_agents, seed=seed)
    result = run_inprocess(expanded, make)
    if out_dir is not None:
        write_result(out_dir / f"{scenario.name}-seed{seed}.json", result)
    row = seed_summary(result)
    row["collision_kinds"] = collision_kinds(row["collided_with"], list(expanded.obstacles))
    return row


def progress_bar(total: int, desc: str, unit: str, quiet: bool = False) -> tqdm:
    """A progress bar on stderr, off when `quiet` and whenever stderr is not a terminal (a log file, CI,
    a pipe), so that logs keep exactly the per-mission lines they had."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=True if quiet else None,
        dynamic_ncols=True,
    )


def progress_line(bar: tqdm, line: str, file: TextIO | None = None) -> None:
    """A line on `file` (stderr unless given): above the bar when it shows (a plain print would tear
    it), else printed."""
    file = sys.stderr if file is None else file  # looked up per call: tests swap sys.stderr
    if bar.disable:
        print(line, file=file, flush=True)
    else:
        bar.write(line, file=file)


def _print_seed(row: dict[str, Any], bar: tqdm) -> None:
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
        _planner_for,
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
                for row in pool.imap(_fly_seed, jobs):
                    rows.append(row)
                    if not quiet:
                        _print_seed(row, bar)
        else:
            for job in jobs:
                rows.append(_fly_seed(job))
                if not quiet:
                    _print_seed(rows[-1], bar)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/evaluate.py", description=__doc__)
    # One file, required, without --protocol; a protocol takes several (default: forest and corridor).
    parser.add_argument("--scenario", nargs="+", default=None, metavar="FILE", help="scenario YAML")
    parser.add_argument(
        "--planner",
        default=None,
        choices=sorted([*PLANNERS, ExpertThroughProjection.name]),
        help="default expert",
    )
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=None,
        help="trained policy (learned planner); with --protocol NAME=PT, once per model planner",
    )
    parser.add_argument("--seeds", default=None, help="e.g. 0-9 or 0,3,5-7 (default 0-9)")
    parser.add_argument("--n", type=int, default=None, help="number of drones (default: the file's)")
    parser.add_argument(
        "--density", type=float, default=None, help="the generator's obstacle density (default: the file's)"
    )
    parser.add_argument(
        "--budget-s",
        type=float,
        default=None,
        help="expert: time budget per replan (default unlimited; with --protocol the paper's 0.35 s)",
    )
    parser.add_argument(
        "--timeout", type=float, default=None, help="mission timeout, sim s (default: the file's)"
    )
    parser.add_argument(
        "--guidance",
        choices=GUIDANCE_SCOPES,
        default="global",
        help="expert: guide around every static obstacle (global) or only those within R (sensed)",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="write each seed's result JSON into this folder (with --protocol: the study's folder)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="seeds flown in parallel processes (default 1; with --protocol, one per CPU core)",
    )
    parser.add_argument(
        "--no-constraint-row",
        action="store_true",
        help="learned: project onto the limits only, without the learned row (diagnostic)",
    )
    parser.add_argument(
        "--goal-source",
        choices=GOAL_SOURCES,
        default=None,
        help="direct: aim straight at the goal (default) or at the scan guide's local goal"
        " (agent/scan_guide.py); learned: override the checkpoint's goal feature (diagnostic)",
    )
    parser.add_argument(
        "--guide-every",
        type=int,
        default=1,
        metavar="K",
        help="direct/learned with a scan guide: search its route on one tick in K (staggered by drone"
        " id), keeping the last target in between; saves CPU (default 1: every tick)",
    )
    parser.add_argument(
        "--qp",
        choices=QP_SOLVERS,
        default="proxqp",
        help="direct/learned: the projection's QP solver, ProxQP (default) or DAQP"
        " (agent/projection_daqp.py)",
    )
    parser.add_argument(
        "--gnn-layers",
        choices=GNN_LAYERS,
        default="torch",
        help="learned: the GNN layers in torch (default) or numpy (agent/policy/numpy_layers.py)",
    )
    add_corridor_args(parser)
    parser.add_argument(
        "--narrow-passages",
        action="store_true",
        help="direct/learned with --corridor and a scan guide: where no route keeps the corridor's"
        " standoff (clearance / share), or a narrower one is 2 m shorter, route at its bare clearance"
        " and let the corridor claim that much room (agent/scan_guide.py narrow_clearances_m)",
    )
    parser.add_argument(
        "--protocol",
        choices=("paper", "quick"),
        default=None,
        help="run the success-rate and travel-time study (launch/study.py) instead of one scenario",
    )
    parser.add_argument(
        "--planners",
        default=None,
        help="with --protocol: comma-separated planners (direct, expert, learned, no_gnn, no_opt,"
        " pointnetpp, no_dmon, with_dmon; the model ones fly the shipped model unless --checkpoint NAME=PT)",
    )
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="with --protocol: fly the missions as tasks of this Ray cluster ('auto', ray://HOST:PORT, or"
        " 'local' to start one here; the optional extra: pip install -e '.[cluster]')",
    )
    parser.add_argument(
        "--condition",
        action="append",
        metavar="N@DENSITY",
        help="with --protocol: fly only this condition of the protocol (repeatable), e.g. 8@0.1",
    )
    parser.add_argument(
        "--max-missions",
        type=int,
        default=None,
        help="with --protocol: fly at most this many of the missions not yet done (seed-major), then"
        " summarise the CSV; run again to go on",
    )
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="with --protocol: fly each mission through the real processes (launch/swarm.py --sim-time,"
        " one at a time) instead of in process",
    )
    args = parser.parse_args(argv)
    if args.protocol is not None and (args.qp != "proxqp" or args.gnn_layers != "torch"):
        parser.error("--qp and --gnn-layers are for one scenario: the --protocol study flies the defaults")
    if args.protocol is not None and args.guide_every != 1:
        parser.error("--guide-every is for one scenario: the --protocol study flies every tick's guide")
    if args.protocol is not None:
        from launch.study import main_from_args  # imported here: study imports this module

        return main_from_args(args)
    if args.planners is not None:
        parser.error("--planners needs --protocol")
    if args.ray is not None or args.distributed or args.condition or args.max_missions is not None:
        parser.error("--ray, --distributed, --condition and --max-missions need --protocol")
    if args.scenario is None:
        parser.error("the following arguments are required: --scenario")
    if len(args.scenario) > 1:
        parser.error("several --scenario files need --protocol")
    try:
        seeds = parse_seeds(args.seeds if args.seeds is not None else "0-9")
        corridor = corridor_from_args(args)
        start = time.perf_counter()
        report = evaluate(
            args.scenario[0],
            seeds,
            args.n,
            args.budget_s,
            args.timeout,
            Path(args.out) if args.out else None,
            expert_config=ExpertConfig(guidance_scope=args.guidance),
            planner=args.planner if args.planner is not None else "expert",
            checkpoint=args.checkpoint[-1] if args.checkpoint else None,
            workers=args.workers if args.workers is not None else 1,
            constraint_row=not args.no_constraint_row,
            corridor=corridor,
            goal_source=args.goal_source,
            density=args.density,
            guide_every=args.guide_every,
            qp=args.qp,
            gnn_layers=args.gnn_layers,
            narrow_passages=args.narrow_passages,
        )
    except (ScenarioError, ValueError, FileNotFoundError, NotImplementedError) as err:
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    report["wall_s"] = time.perf_counter() - start
    s = report["summary"]
    if args.json:
        print(json.dumps(report, indent=2, default=float))
    else:
        mtt = s["mean_travel_time_s"]
        print(
            f"{report['scenario']} ({report['planner']}"
            f"{'' if corridor is None else f', corridor {corridor.clearance_m} m share {corridor.share}'}"
            f"{'' if args.goal_source is None else f', goal {args.goal_source}'}"
            f"{'' if args.guide_every == 1 else f', guide route every {args.guide_every} ticks'}"
            f"{'' if args.qp == 'proxqp' else f', QP {args.qp}'}"
            f"{'' if args.gnn_layers == 'torch' else f', GNN layers {args.gnn_layers}'}"
            f"{', narrow passages' if args.narrow_passages else ''}"
            f"{'' if args.density is None else f', density {args.density:g}'}):"
            f" success {s['successes']}/{s['missions']}"
            f" ({100 * s['success_rate']:.0f}%), drones reached {s['reached']}/{s['drones']},"
            f" missions with collisions {s['collision_missions']} (collisions {s['collision_kinds']}),"
            f" mean travel time {mtt if mtt is None else round(mtt, 2)} s,"
            f" replan p50 {s['replan_ms_p50_median']:.1f} ms p99 max {s['replan_ms_p99_max']:.1f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
