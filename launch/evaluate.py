"""`python launch/evaluate.py --scenario FILE --seeds 0-9 [--planner learned|direct|expert]
[--checkpoint PT] [--n 8] [--budget-s X] [--json]`: fly a planner in process
(launch/evaluation/inprocess.py: the
sim-time runtime's tick order, no Zenoh, fast) over seeds and report, per seed, success, collisions,
travel times and replan latency, then the success rate and the mean travel time of the agents that
reached their goals. The planner and its settings default as `launch/swarm.py --sim-time` flies them
(agent/planners/settings.py: the shipped model in its scan corridor where one fits the scenario's
drone). A progress line per seed goes to stderr; `--json` prints one JSON document.

`--protocol paper|quick --planners expert,direct,learned,... [--scenario FILE ...] --out DIR
[--checkpoint NAME=PT ...]` runs the paper's success-rate and travel-time study instead
(launch/evaluation/study.py): a process pool, a missions CSV that a rerun resumes, a summary and two panels.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from agent.planners import PLANNERS, DroneConfig
from agent.planners.settings import IN_PROCESS_PLANNERS, add_planner_args, settings_from_args
from comms.ranges import parse_ranges
from launch.evaluation.missions import evaluate
from world.scenarios import ScenarioError, load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/evaluate.py", description=__doc__)
    # One file, required, without --protocol; a protocol takes several (default: forest and corridor).
    parser.add_argument("--scenario", nargs="+", default=None, metavar="FILE", help="scenario YAML")
    # --checkpoint is evaluate's own: with --protocol it names one model per planner.
    add_planner_args(parser, planners=sorted([*PLANNERS, *IN_PROCESS_PLANNERS]), omit=("checkpoint",))
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=None,
        help="trained policy (learned planner; default: the shipped one trained for the scenario's drone);"
        " with --protocol NAME=PT, once per model planner",
    )
    parser.add_argument("--seeds", default=None, help="e.g. 0-9 or 0,3,5-7 (default 0-9)")
    parser.add_argument("--n", type=int, default=None, help="number of drones (default: the file's)")
    parser.add_argument(
        "--density", type=float, default=None, help="the generator's obstacle density (default: the file's)"
    )
    parser.add_argument(
        "--timeout", type=float, default=None, help="mission timeout, sim s (default: the file's)"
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
        "--protocol",
        choices=("paper", "quick"),
        default=None,
        help="run the success-rate and travel-time study (launch/evaluation/study.py), not one scenario",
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
    if args.protocol is not None and (args.qp is not None or args.gnn_layers is not None):
        parser.error("--qp and --gnn-layers are for one scenario: the --protocol study flies the defaults")
    if args.protocol is not None and args.guide_every is not None:
        parser.error("--guide-every is for one scenario: the --protocol study flies every tick's guide")
    if args.protocol is not None:
        from launch.evaluation.study import main_from_args  # imported here: a plain sweep needs none of it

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
        seeds = list(parse_ranges(args.seeds if args.seeds is not None else "0-9", "--seeds"))
        drone = DroneConfig.from_scenario(load_scenario(args.scenario[0]))
        checkpoint = args.checkpoint[-1] if args.checkpoint else None
        # In process is sim time: the defaults of `swarm.py --sim-time`.
        settings = settings_from_args(args, drone, sim_time=True, say=_note, checkpoint=checkpoint)
        start = time.perf_counter()
        report = evaluate(
            args.scenario[0],
            seeds,
            settings,
            n_agents=args.n,
            timeout_s=args.timeout,
            out_dir=Path(args.out) if args.out else None,
            workers=args.workers if args.workers is not None else 1,
            density=args.density,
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
        corridor = settings.corridor
        print(
            f"{report['scenario']} ({report['planner']}"
            f"{'' if corridor is None else f', corridor {corridor.clearance_m} m share {corridor.share}'}"
            f"{'' if settings.goal_source is None else f', goal {settings.goal_source}'}"
            f"{'' if settings.guide_every == 1 else f', guide route every {settings.guide_every} ticks'}"
            f"{'' if settings.qp == 'proxqp' else f', QP {settings.qp}'}"
            f"{'' if settings.gnn_layers == 'torch' else f', GNN layers {settings.gnn_layers}'}"
            f"{', narrow passages' if settings.narrow_passages else ''}"
            f"{'' if args.density is None else f', density {args.density:g}'}):"
            f" success {s['successes']}/{s['missions']}"
            f" ({100 * s['success_rate']:.0f}%), drones reached {s['reached']}/{s['drones']},"
            f" missions with collisions {s['collision_missions']} (collisions {s['collision_kinds']}),"
            f" mean travel time {mtt if mtt is None else round(mtt, 2)} s,"
            f" replan p50 {s['replan_ms_p50_median']:.1f} ms p99 max {s['replan_ms_p99_max']:.1f} ms"
        )
    return 0


def _note(text: str) -> None:
    print(f"evaluate: {text}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
