"""`python -m agent --id K --scenario FILE --planner NAME --connect ENDPOINT`: one drone's process."""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys
from pathlib import Path
from typing import NoReturn

from agent.node import NodeConfig, run_agent
from agent.plan_slots import parse_plan_slots
from agent.planners import DroneConfig
from agent.planners.base import Planner
from agent.planners.settings import PlannerSettings, add_planner_args, settings_from_args
from agent.warm_up import warm_up
from comms.exit import run_then_exit
from comms.layer_routes import LAYER_ROUTES, RouteConfig
from comms.scenario_files import load_scenario
from comms.scenario_schema import Scenario, ScenarioError
from comms.session import ZenohOptions, add_zenoh_args


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m agent", description=__doc__)
    parser.add_argument("--id", type=int, required=True, help="this drone's id (0..N-1)")
    parser.add_argument("--scenario", required=True, help="scenario YAML (for limits and sensing)")
    add_planner_args(parser)  # resolved by the rules every front end shares (launched agents get all)
    parser.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="lower this process's CPU priority by N (os.nice, 0-19) before planning: on cores shared with"
        " the world, which stands in for physics and sensors, planning must not delay its ticks (default 0)",
    )
    parser.add_argument("--sim-time", action="store_true", help="lockstep with the world's ticks")
    parser.add_argument(
        "--plan-slots",
        default="off",
        metavar="N|auto|off",
        help="real time: plan only while holding one of N slots shared by this machine's agents (auto: its"
        " cores), so that plans run to completion instead of all sharing the cores (agent/plan_slots.py;"
        " default off)",
    )
    parser.add_argument(
        "--plan-slot-dir", default=None, help="with --plan-slots: the directory of the slots' lock files"
    )
    parser.add_argument("--stats-out", default=None, help="write this agent's own stats (JSON) at exit")
    parser.add_argument(
        "--neighbour-wait-s",
        type=float,
        default=NodeConfig.neighbour_wait_s,
        help="sim time: how long to wait for the neighbours' layer messages before planning without them",
    )
    parser.add_argument(
        "--layer-routes",
        choices=LAYER_ROUTES,
        default="neighbours",
        help="learned: receive the layer messages of the drones near this one only (default), or of all"
        " (one wildcard; a benchmark baseline); comms/layer_routes.py",
    )
    parser.add_argument("--log-level", default="WARNING")
    add_zenoh_args(parser)
    return parser.parse_args(argv)


def planner_settings(args: argparse.Namespace, scenario: Scenario) -> PlannerSettings:
    """The settings the agent's planner flags ask for, for the scenario's drone, in sim time or real
    time as the process runs (agent/planners/settings.py; the launchers pass every one). ValueError
    for a bad combination."""
    drone = DroneConfig.from_scenario(scenario)
    return settings_from_args(args, drone, args.sim_time, say=lambda note: print(f"agent {args.id}: {note}"))


def planner_from_args(args: argparse.Namespace, scenario: Scenario) -> Planner:
    """The planner the agent's flags name, for the scenario's drone (what `main` flies; the plan-replay
    benchmark builds its planners so too). ValueError / FileNotFoundError / NotImplementedError for a
    bad combination."""
    return planner_settings(args, scenario).build(DroneConfig.from_scenario(scenario), args.id, args.sim_time)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format=f"agent {args.id}: %(levelname)s %(message)s")
    if args.id < 0:
        print(f"agent: --id must be >= 0, got {args.id}", file=sys.stderr)
        return 2
    if not 0 <= args.nice <= 19:
        print(f"agent {args.id}: --nice must be 0-19 (a lower priority), got {args.nice}", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
        config = DroneConfig.from_scenario(scenario)
        settings = planner_settings(args, scenario)
        planner = settings.build(config, args.id, args.sim_time)
        if not args.sim_time:
            # Real time: the process's first plans are slow; spend them before the first scan.
            spent = warm_up(settings.build(config, args.id, args.sim_time), 1.0 / scenario.sensing.rate_hz)
            logging.getLogger(__name__).info("warmed up in %.2f s", spent)
    except (ScenarioError, ValueError, FileNotFoundError, NotImplementedError) as err:
        print(f"agent {args.id}: {err}", file=sys.stderr)
        return 2
    try:
        node_config = NodeConfig(
            agent_id=args.id,
            sim_time=args.sim_time,
            plan_slots=parse_plan_slots(args.plan_slots),
            plan_slot_dir=Path(args.plan_slot_dir) if args.plan_slot_dir else None,
            neighbour_wait_s=args.neighbour_wait_s,
            stats_path=Path(args.stats_out) if args.stats_out else None,
            routes=None
            if args.layer_routes == "all"
            else RouteConfig.for_drones(
                config.sensing_range, config.limits.v_max, 1.0 / scenario.sensing.rate_hz
            ),
        )
    except ValueError as err:
        print(f"agent {args.id}: {err}", file=sys.stderr)
        return 2
    if args.nice:
        lower_priority(args.nice)
    # What set-up built (the model, the planner's tables) into the permanent generation: a later full
    # collection need not walk it (in process, one full collection in 960 plans took 62 ms).
    gc.collect()
    gc.freeze()
    return run_agent(node_config, planner, ZenohOptions.from_args(args))


AUTOGROUP = Path("/proc/self/autogroup")


def autogroup_nice() -> int | None:
    """This process's session group's nice value (`/autogroup-<n> nice <v>`), or None where the kernel
    or container gives no readable one (no file, or a file that reads empty, as on the CI machines)."""
    try:
        fields = AUTOGROUP.read_text().split()
    except OSError:
        return None
    if len(fields) != 3 or fields[1] != "nice":
        return None
    try:
        return int(fields[2])
    except ValueError:
        return None


def lower_priority(steps: int) -> None:
    """This process `steps` below the default CPU priority: os.nice for its threads (those started
    after inherit it) and, where Linux groups processes by session for scheduling (autogroup, on by
    default on desktop kernels), its session's group too when it leads that session, as every agent
    the launcher starts does (one run from a shell shares the shell's group: that is left alone).
    There a process's nice value only ranks it within its group, and each agent is a session of its
    own (launch/zygote.py), so without the group's nice the world's group gets a 1/(N + 2) share of
    the cores like any agent: measured with 16 learned agents, its LiDAR round p99 was about 100 ms
    against 12 ms beside cheap agents."""
    os.nice(steps)
    if os.getsid(0) != os.getpid():
        return  # not a session of its own (run from a shell): its group is the shell's, not ours to lower
    try:
        AUTOGROUP.write_text(str(steps))
    except OSError:  # no autogroup (a kernel without it, a container's /proc): os.nice is the ranking
        pass


def main_then_exit(argv: list[str] | None = None) -> NoReturn:
    """main(), then leave without interpreter finalization (comms/exit.py says why). The bus is closed
    and the stats written by the time main returns."""
    run_then_exit(lambda: main(argv))


if __name__ == "__main__":
    main_then_exit()
