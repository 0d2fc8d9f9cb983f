"""`python launch/bench.py --json`: measured figures, each beside its baseline from the same run.

Sections (select with --only): projection (ProxQP, tuned ProxQP, DAQP and OSQP on flight-like QP sequences),
codec (scan message encode+decode), zenoh (put-to-callback latency between two processes vs a TCP echo),
lidar (16 drones x 1504 rays: the ray scene vs a Python mj_ray loop), world (step rate), policy (one learned
plan at 1500 points and at the default scene's median scan, FLOPs vs sgemm rate, memory), expert (replan
time, 8 drones at 10% density), tracking (Crazyflie mode: SE(3) controller errors on a figure-eight and on
B-spline plans at 1 m/s, and the sim-time speed of 16 Crazyflies against the kinematic mode), shipped (the
shipped model's whole plan, scan guide and corridor QP included, 16 drones in process), replay (a recorded
16-drone flight replayed plan by plan on one core, per-stage CPU, outputs checked: agent/plan_replay.py;
`--recording` replays a given one), and only when asked, swarm (8, 16, 24 and 32 learned agents in real time
through the real processes, each size with the per-neighbour layer routes and with the old all-layers
wildcard: `launch/bench.py realtime --compare routes`). Speed figures are not asserted by tests: run this by
hand and read the ratios.

The slower experiments are sub-commands, each with its own --help (see the list below). The code of
every benchmark lives in launch/benchmarks/.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time

# Sub-command -> (its module in launch/benchmarks/, a line for the help). Each module's main(argv) parses
# the rest of the command line itself.
SUBCOMMANDS = {
    "realtime": (
        "launch.benchmarks.realtime",
        "realtime --compare OPTION [--n 16] [--planners direct,learned]: the default real-time swarm"
        " without and with one option",
    ),
    "faults": (
        "launch.benchmarks.faults",
        "faults [--only kill|loss] | faults study: how fast neighbours drop a SIGKILLed agent; success under"
        " loss; the fault study (scenes x seeds x planners x faults)",
    ),
    "hosts": (
        "launch.benchmarks.hosts",
        "hosts [--only latency|learned]: what a second router costs (agents on another host)",
    ),
    "lease": (
        "launch.benchmarks.lease",
        "lease [--lease-ms MS ...] [--signal SIGKILL SIGSTOP]: the liveliness-lease experiment",
    ),
    "projection-replay": (
        "launch.benchmarks.projection_replay",
        "projection-replay [--calls FILE] [--daqp] [--cold]: recorded or synthetic projections through"
        " two projectors",
    ),
    "scan-guide": (
        "launch.benchmarks.scan_guide",
        "scan-guide [--calls FILE.pkl]: the scan guide against the algorithm it replaced",
    ),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in SUBCOMMANDS:
        module = importlib.import_module(SUBCOMMANDS[argv[0]][0])
        return module.main(argv[1:]) or 0
    from launch.benchmarks.plan import bench_plan_replay
    from launch.benchmarks.sections import ON_REQUEST, sections

    table = sections()
    parser = argparse.ArgumentParser(
        prog="launch/bench.py",
        usage="%(prog)s [--json] [--only SECTION ...] [--recording RUN.mcap]\n"
        "       %(prog)s SUB-COMMAND [its options]",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="sub-commands (launch/bench.py SUB-COMMAND --help for their options):\n"
        + "\n".join(f"  {line}" for _module, line in SUBCOMMANDS.values()),
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--only", action="append", choices=sorted(table), help="run only these sections")
    parser.add_argument(
        "--recording",
        default=None,
        metavar="RUN.mcap",
        help="replay: this recording (a sim-time flight with the section's flags) instead of a new one",
    )
    args = parser.parse_args(argv)
    if args.recording is not None:
        table["replay"] = lambda: bench_plan_replay(args.recording)
    chosen = args.only or [name for name in table if name not in ON_REQUEST]
    out: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m": os.getloadavg()[0],
        }
    }
    for name in chosen:
        start = time.perf_counter()
        if not args.json:
            print(f"bench: {name}...", file=sys.stderr, flush=True)
        out[name] = table[name]()
        out[name]["bench_s"] = round(time.perf_counter() - start, 2)
    print(json.dumps(out, indent=None if args.json else 2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
