"""`python -m world --scenario FILE --n N --connect ENDPOINT`: the world process."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
from pathlib import Path

from comms.bus import Bus
from comms.exit import run_then_exit
from comms.session import ZenohOptions, add_zenoh_args
from world.node import WorldNode, WorldNodeConfig
from world.pacing import PaceConfig
from world.scenarios import ScenarioError, expand, load_scenario
from world.sim import World


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m world", description=__doc__)
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--n", type=int, default=None, help="number of agents (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=None, help="default: the scenario's")
    parser.add_argument("--timeout", type=float, default=None, help="mission timeout, sim seconds")
    parser.add_argument("--sim-time", action="store_true")
    parser.add_argument(
        "--rtf",
        default="1",
        help="real time: the clock's pace, sim seconds per wall second, in [0.25, 1], or 'auto' to find"
        " the fastest pace at which the agents answer 99 %% of scans in time (default: 1)",
    )
    parser.add_argument("--planner", default="unknown", help="recorded in the result file")
    parser.add_argument("--result", default=None, help="where to write the world's result JSON")
    parser.add_argument("--tick-deadline", type=float, default=10.0, help="sim time: wall s to wait per tick")
    parser.add_argument("--startup-timeout", type=float, default=60.0)
    parser.add_argument("--log-level", default="WARNING")
    add_zenoh_args(parser)
    return parser.parse_args(argv)


def build_world(scenario_path: str, n: int | None, seed: int | None, timeout: float | None) -> World:
    scenario = load_scenario(scenario_path)
    if timeout is not None:
        scenario = dataclasses.replace(scenario, timeout_s=float(timeout))
    return World(expand(scenario, n_agents=n, seed=seed))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="world: %(levelname)s %(message)s")
    try:
        pace = PaceConfig.parse(args.rtf)
        if args.sim_time and (pace.auto or pace.rtf != 1.0):
            raise ValueError("--rtf: sim time has no pace (each tick waits for every answer)")
        world = build_world(args.scenario, args.n, args.seed, args.timeout)
    except (ScenarioError, ValueError) as err:
        print(f"world: {err}", file=sys.stderr)
        return 2
    config = WorldNodeConfig(
        sim_time=args.sim_time,
        planner=args.planner,
        tick_deadline_s=args.tick_deadline,
        startup_timeout_s=args.startup_timeout,
        result_path=Path(args.result) if args.result else None,
        pace=pace,
    )
    with Bus(ZenohOptions.from_args(args), name="world") as bus:
        node = WorldNode(world, bus, config)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: node.stop.set())
        node.run()
    return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
