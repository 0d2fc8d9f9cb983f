"""Run a swarm: `python launch/swarm.py --n 16`.

Starts a Zenoh router on loopback, the world process and one OS process per drone (each in its own
process group), prints the router endpoint and the run's monitor config (attach your own subscribers
to swarm/** with `--config RUN/monitor.json5`) and a live progress line, injects the faults asked for,
and writes one result file. On exit or Ctrl-C every child is stopped: SIGTERM, then SIGKILL after a
grace period.

Faults: network ones (--delay-ms, --jitter-ms, --loss, --loss-burst, --gilbert-elliott, --partition) are
applied by every receiving process (comms/faults.py); process ones are signals from here, at sim times:
--kill ID@S (SIGKILL), --stop ID@S:DUR (SIGSTOP, then SIGCONT DUR wall seconds later), --kill-world S,
--kill-random FRACTION[@FROM:TO] (seeded agents and times). Each injected fault is listed in the result
file (`faults`) and, with the world's own events, in one time-ordered `timeline`.

A scenario file may write its faults down: a `faults:` block with the flags' vocabulary (delay_ms,
jitter_ms, loss, loss_burst, gilbert_elliott, keys, seed, partitions, kill, stop, kill_world, kill_random;
docs/faults.md, example scenarios/faults-crossing.yaml). Flags given as well take precedence
(see the end of --help); the output says where each fault came from, and each entry of the result's
`faults` says it too (`origin`: scenario or flag).

Secured by default (comms/security.py): credentials minted for the run, every process a Zenoh client
of the router, and the router's ACL lets agent K publish only its own keys, the world only its own,
monitors nothing. --insecure turns that off (peers, no authentication) for experiments.

Several hosts: --remote-agents [NAME=]IDS (repeatable) leaves those agents to another machine. The
launcher writes RUN/hosts/NAME.json (the one file that host needs: its credentials and the run's agent
settings), prints the launch/host.py command to run there, and waits up to --remote-timeout seconds for
their presence before tick 0. Kills and stops of remote agents are carried out by their host's launcher
(it hears the launcher's notices on swarm/launch/kills and swarm/launch/stops).
"""

from __future__ import annotations

import argparse
import sys

from agent.planners.settings import add_planner_args
from comms.faults import (
    FAULT_FILE_KEYS,
    KILL_RANDOM_WINDOW_S,
    KillRandomSpec,
    KillSpec,
    StopSpec,
    add_fault_args,
    sim_seconds,
)
from comms.layer_routes import LAYER_ROUTES
from comms.recording import RECORDING_NAME
from comms.session import LOOPBACK_ANY_PORT
from launch.paths import ROOT
from launch.run.config import REAL_TIME_AGENT_NICE, REAL_TIME_PLAN_SLOTS, ConfigError, config_from_args
from launch.run.faults import FAULT_PRECEDENCE_HELP
from launch.run.remote import REMOTE_TIMEOUT_S, RemoteSpec
from launch.run.run import run
from launch.run.supervise import WORLD_LOSS_EXIT_BOUND_S

DEFAULT_SCENARIO = ROOT / "scenarios" / "default.yaml"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; launch/run/config.py config_from_args resolves and checks it."""
    parser = argparse.ArgumentParser(
        prog="launch/swarm.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    everyday = parser.add_argument_group("everyday")
    everyday.add_argument("--n", type=int, default=None, help="number of drones (default: the scenario's)")
    everyday.add_argument(
        "--scenario", default=str(DEFAULT_SCENARIO), help="scenario YAML (default: scenarios/default.yaml)"
    )
    # The planner group (agent/planners/settings.py): resolved by config_from_args, for every agent.
    add_planner_args(parser)
    tuning = parser.add_argument_group(
        "advanced real-time tuning", "defaults measured on shared cores; sim time ignores most of them"
    )
    faults = parser.add_argument_group(
        "process faults (signals from the launcher, at sim times; comms/faults.py for the network ones)"
    )
    hosts = parser.add_argument_group("several hosts (docs/hosts.md)")
    process = parser.add_argument_group("processes and security")
    tuning.add_argument(
        "--agent-nice",
        type=int,
        default=None,
        metavar="N",
        help="start every agent N steps of CPU priority below the world (os.nice, 0-19), so that planning"
        " on shared cores does not delay the world's ticks (default: "
        f"{REAL_TIME_AGENT_NICE} in real time, 0 in sim time)",
    )
    tuning.add_argument(
        "--plan-slots",
        default=None,
        metavar="N|auto|off",
        help="real time: each agent plans only while holding one of N slots shared by the machine's"
        " agents (auto: one per core), so that plans run to completion instead of sharing the cores"
        f" (agent/plan_slots.py; default: {REAL_TIME_PLAN_SLOTS} in real time, off in sim time)",
    )
    tuning.add_argument(
        "--layer-routes",
        choices=LAYER_ROUTES,
        default="neighbours",
        help="learned: each agent receives the layer messages of the drones near it only (default), or of"
        " all drones (a baseline for benchmarks); comms/layer_routes.py",
    )
    everyday.add_argument("--seed", type=int, default=None, help="the run's seed (default: the scenario's)")
    everyday.add_argument(
        "--sim-time",
        action="store_true",
        help="sim time: lockstep ticks, the world waits for every plan (deterministic per seed);"
        " default: real time",
    )
    tuning.add_argument(
        "--rtf",
        default=None,
        metavar="X|auto",
        help="real time: run the world's clock at X times wall time (0.25 <= X <= 1; the agents still plan"
        " asynchronously and a late plan is still late), or 'auto': the fastest pace at which the"
        " agents answer 99 %% of scans in time, found during the run (world/pacing.py; default: 1)",
    )
    everyday.add_argument(
        "--timeout", type=float, default=None, help="mission timeout in sim seconds (default: the scenario's)"
    )
    tuning.add_argument(
        "--tick-deadline",
        type=float,
        default=None,
        metavar="S",
        help="sim time: wall seconds the world waits for a tick's trajectories (default the world's, 10);"
        " with --loss every lost scan or traj costs one such wait",
    )
    everyday.add_argument(
        "--out", default=str(ROOT / "runs"), help="runs are written under this folder (default: runs/)"
    )
    hosts.add_argument(
        "--listen",
        default=LOOPBACK_ANY_PORT,
        help="router endpoint (default: %(default)s, a free loopback port)",
    )
    faults.add_argument(
        "--kill",
        type=KillSpec.parse,
        action="append",
        default=[],
        metavar="ID@SECONDS",
        help="SIGKILL that agent at that sim time (repeatable)",
    )
    faults.add_argument(
        "--stop",
        type=StopSpec.parse,
        action="append",
        default=[],
        metavar="ID@SECONDS:DURATION",
        help="SIGSTOP that agent at that sim time and SIGCONT it DURATION wall seconds later (repeatable;"
        " a remote agent's host carries it out, told on swarm/launch/stops)",
    )
    faults.add_argument(
        "--kill-world",
        type=sim_seconds,
        default=None,
        metavar="SECONDS",
        help=f"SIGKILL the world at that sim time; every agent then exits by itself (within"
        f" {WORLD_LOSS_EXIT_BOUND_S:g} s, measured and recorded) and result.json holds what the launcher saw",
    )
    faults.add_argument(
        "--kill-random",
        type=KillRandomSpec.parse,
        default=None,
        metavar="FRACTION[@FROM:TO]",
        help="SIGKILL that fraction of the agents (rounded), drawn with the fault seed, each at a seeded"
        f" sim time in [FROM, TO] (default {KILL_RANDOM_WINDOW_S[0]:g}:{KILL_RANDOM_WINDOW_S[1]:g})",
    )
    hosts.add_argument(
        "--remote-agents",
        type=RemoteSpec.parse,
        action="append",
        default=[],
        metavar="[NAME=]IDS",
        help="these agents (e.g. 8-15) run on another host: python launch/host.py there, with the host"
        " file this run writes (RUN/hosts/NAME.json); repeatable, one per host. The router must listen"
        " where that host reaches it (--listen tcp/0.0.0.0:7447)",
    )
    hosts.add_argument(
        "--remote-timeout",
        type=float,
        default=REMOTE_TIMEOUT_S,
        metavar="S",
        help="wall seconds to wait for the remote agents' presence before tick 0 (default %(default)s)",
    )
    process.add_argument(
        "--grace", type=float, default=3.0, help="seconds between SIGTERM and SIGKILL (default: %(default)s)"
    )
    everyday.add_argument("--quiet", action="store_true", help="no live progress line")
    everyday.add_argument(
        "--viz",
        nargs="?",
        const="",
        default=None,
        metavar="FILE.rrd",
        help="open the 3D view (launch/viz.py, the optional rerun-sdk extra: pip install -e .[viz]) on"
        " the run: a native viewer, or with FILE.rrd a Rerun file to open later (headless machines)",
    )
    everyday.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        default=None,
        metavar="PORT",
        help="serve the run live to the Foxglove app (launch/foxglove_live.py, the optional foxglove-sdk"
        " extra: pip install -e .[foxglove]) on ws://localhost:PORT (default 8765; docs/FOXGLOVE.md)",
    )
    everyday.add_argument(
        "--record",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=f"write every swarm/** message of the run into {RECORDING_NAME} in the run folder"
        " (comms/recording.py; replay: launch/replay.py, plots: launch/plot.py). On by default: on the"
        " 16-drone real-time run it changed no real-time figure beyond run-to-run noise"
        " (launch/bench.py realtime); the file is about 0.5 MB a second there, more in a forest"
        " (docs/recordings.md). --no-record turns it off",
    )
    process.add_argument(
        "--insecure",
        action="store_true",
        help="no credentials and no access control: any process that reaches the router may publish on"
        " any key (agents are peers that talk directly). For experiments only",
    )
    process.add_argument(
        "--no-fork-server",
        action="store_true",
        help="start each agent as a fresh interpreter, not forked from launch/zygote.py",
    )
    faults.add_argument(
        "--no-scenario-faults",
        action="store_true",
        help="ignore the scenario file's faults: block (fly the same experiment without its faults, or with"
        " the flags' only)",
    )
    add_fault_args(parser)  # --delay-ms --jitter-ms --loss --fault-keys --fault-seed: world and agents
    parser.epilog = FAULT_PRECEDENCE_HELP
    # Which fault flags the command line gave (a flag overrides the scenario's value, a default does
    # not): argparse leaves an attribute that is already in the namespace alone unless the flag is given.
    dests = [dest for dest, _flag in FAULT_FILE_KEYS.values()]
    args = parser.parse_args(argv, namespace=argparse.Namespace(**dict.fromkeys(dests)))
    args.fault_flags_given = frozenset(d for d in dests if getattr(args, d) is not None)
    for dest in dests:
        if dest not in args.fault_flags_given:
            setattr(args, dest, parser.get_default(dest))
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # Everything is resolved and checked before any process starts: a bad flag is a usage error.
    try:
        config = config_from_args(args, say=lambda note: print(f"swarm: {note}"))
    except ConfigError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 2
    return run(config)


if __name__ == "__main__":
    sys.exit(main())
