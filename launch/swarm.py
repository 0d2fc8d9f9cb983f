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
comms/README.md "Faults", example scenarios/faults-crossing.yaml). Flags given as well take precedence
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
import importlib.util
import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.node import NodeConfig
from agent.plan_slots import parse_plan_slots
from agent.planners import DroneConfig
from agent.planners.settings import PlannerSettings, add_planner_args, settings_from_args
from comms import keys
from comms.bus import Bus
from comms.faults import (
    FAULT_FILE_KEYS,
    FAULT_LIST_KEYS,
    KILL_RANDOM_WINDOW_S,
    LOSS_MODEL_KEYS,
    ORIGIN_FLAG,
    ORIGIN_SCENARIO,
    FaultConfig,
    FaultPlan,
    KillRandomSpec,
    KillSpec,
    StopSpec,
    add_fault_args,
    faults_from_args,
    merge_fault_plans,
    sim_seconds,
)
from comms.layer_routes import LAYER_ROUTES
from comms.ranges import format_ranges, parse_ranges
from comms.recorder import Recorder
from comms.security import (
    HOSTS_DIR,
    LAUNCHER_USER,
    MONITOR_CONFIG_NAME,
    WORLD_USER,
    HostCredentials,
    RunSecurity,
    SecurityError,
    agent_user,
    check_host_name,
    host_user,
    write_client_config,
)
from comms.session import LOOPBACK_ANY_PORT, Router, ZenohOptions
from launch.processes import FORKABLE_PLANNERS, ProcessGroup, agent_argv, child_environment
from launch.viz import SUBSCRIBED_LINE
from world.pacing import PaceConfig
from world.scenarios import ScenarioError, expand, load_scenario
from world.sim import RESULT_SCHEMA_VERSION, write_result

ROOT = Path(__file__).resolve().parents[1]
# The precedence of the flags over a scenario's faults: block (comms/faults.py merge_fault_plans); the end
# of --help (raw text: the description's formatter keeps line breaks).
FAULT_PRECEDENCE_HELP = """\
faults from the scenario file and from flags (the file's faults: block, comms/README.md "Faults"):
  a flag replaces the file's value of its setting: --delay-ms, --jitter-ms, --fault-keys, --fault-seed,
  --kill-world, --kill-random; any of --loss, --loss-burst, --gilbert-elliott replaces the file's whole
  loss model (loss, loss_burst, gilbert_elliott together); --partition, --kill and --stop add to the
  file's partitions, kill and stop lists. --no-scenario-faults ignores the file's block."""
DEFAULT_SCENARIO = ROOT / "scenarios" / "default.yaml"
VIEWER_START_S = 30.0  # how long --viz waits for the viewer to subscribe before the world starts
# In real time the agents run 10 steps of CPU priority below the world and the launcher (the router):
# the world stands in for physics and sensors, which no drone's computer slows down, and at equal
# priority, with each agent a scheduling group of its own (Linux autogroup), 16 learned agents left
# the world a 1/18 share in their bursts: its LiDAR round p99 was ~100 ms (12 ms beside cheap agents)
# and 18 % of the ticks were answered in time; at nice 5 33 %, at 10 42 %, at 19 37 % (one run each,
# docs/NOTES.md, twelfth session).
REAL_TIME_AGENT_NICE = 10
# In real time every agent plans only while it holds one of the machine's plan slots, one per core
# (agent/plan_slots.py), so plans run to completion instead of all sharing the cores. 16 learned agents
# on a 2-core VM, four alternating pairs: the world took trajectories 1.8 ticks old on average against
# 5.3 without slots; 61/64 drones reached and 1 collision against 47/64 and 14 (docs/NOTES.md,
# "Fourteenth session"). In sim time the world waits for every plan: no slots.
REAL_TIME_PLAN_SLOTS = "auto"
RECORDING_NAME = "run.mcap"  # in the run folder; format: comms/recording.py
# Seconds to wait, after the world exits, for its result message to reach the recorder.
RESULT_WAIT_S = 2.0
# After --kill-world: every agent exits by itself within this bound (agent/node.py: its watch of the
# world's token stops it). Measured on the shared 2-core machine: comms/README.md "Faults".
WORLD_LOSS_EXIT_BOUND_S = 2.0
# How long the launcher waits for them (and so measures) before stopping the stragglers itself.
WORLD_LOSS_EXIT_WAIT_S = 10.0
# Wall seconds the launcher waits for remote agents' presence before it gives up (--remote-timeout):
# long enough to copy a host file and start launch/host.py by hand.
REMOTE_TIMEOUT_S = 120.0
LOCAL_HOST = "local"  # the launcher's own host, in result.json's `hosts`


@dataclass(frozen=True)
class RemoteSpec:
    """--remote-agents [NAME=]IDS: agents that run on another host, behind its own router."""

    name: str | None
    agents: tuple[int, ...]

    @classmethod
    def parse(cls, text: str) -> RemoteSpec:
        name, eq, ids = text.rpartition("=")
        try:
            spec = cls(check_host_name(name) if eq else None, parse_ranges(ids, "agent ids"))
        except ValueError as err:
            raise argparse.ArgumentTypeError(
                f"--remote-agents expects [NAME=]IDS (e.g. 8-15 or gpu1=8-15): {err}"
            ) from None
        if spec.name == LOCAL_HOST:
            raise argparse.ArgumentTypeError(f"--remote-agents: {LOCAL_HOST!r} names this host")
        return spec


def remote_hosts(specs: list[RemoteSpec], n: int) -> dict[str, tuple[int, ...]]:
    """Host name -> agent ids (unnamed hosts are remote-1, remote-2, ...); ValueError naming the clash."""
    hosts: dict[str, tuple[int, ...]] = {}
    owner: dict[int, str] = {}
    for k, spec in enumerate(specs, start=1):
        name = spec.name or f"remote-{k}"
        if name in hosts:
            raise ValueError(f"--remote-agents names host {name!r} twice")
        for agent in spec.agents:
            if agent >= n:
                raise ValueError(f"--remote-agents names agent {agent}: there are only agents 0..{n - 1}")
            if agent in owner:
                raise ValueError(
                    f"--remote-agents gives agent {agent} to two hosts: {owner[agent]!r} and {name!r}"
                )
            owner[agent] = name
        hosts[name] = spec.agents
    return hosts


# (label, origin) of a fault: the flag or the faults: block's key that asked for it, as the output and the
# result's `detail` name it, and ORIGIN_FLAG or ORIGIN_SCENARIO.
Sourced = tuple[str, str]


@dataclass
class RunFaults:
    """The run's faults, each with where it came from: the scenario's `faults:` block and the flags,
    merged by the precedence rule (FAULT_PRECEDENCE_HELP, comms/faults.py merge_fault_plans)."""

    network: FaultConfig  # what every receiving process applies
    kills: list[tuple[KillSpec, str, str]]  # (spec, label, origin): the file's, the flags', the random draws
    stops: list[tuple[StopSpec, str, str]]
    kill_world: tuple[float, str, str] | None
    kill_random: tuple[KillRandomSpec, str, str] | None
    partitions: list[Sourced]  # of each of network.partitions, in its order
    origins: dict[str, str]  # each setting of the merged plan -> ORIGIN_SCENARIO or ORIGIN_FLAG
    file_plan: FaultPlan = field(default_factory=FaultPlan)
    flag_plan: FaultPlan = field(default_factory=FaultPlan)
    ignored: FaultPlan | None = None  # the file's block, under --no-scenario-faults


def _label(key: str, origin: str) -> str:
    return FAULT_FILE_KEYS[key][1] if origin == ORIGIN_FLAG else f"faults.{key}"


def resolve_faults(args: argparse.Namespace, scenario: Any, expanded: Any) -> RunFaults:
    """The scenario's faults: block and the flags given (args.fault_flags_given), merged; the random
    kills drawn for the run's agents. ValueError naming the flag or the block's key that does not fit."""
    block: FaultPlan = scenario.faults or FaultPlan()
    file_plan = FaultPlan() if args.no_scenario_faults else block
    flag_plan = FaultPlan.from_args(args, getattr(args, "fault_flags_given", frozenset()))
    plan, origins = merge_fault_plans(file_plan, flag_plan)
    # Partitions are timed by message ticks: the world ticks at the scenario's sensing rate.
    tick_hz = (
        args.fault_tick_hz if getattr(args, "fault_tick_hz", None) is not None else scenario.sensing.rate_hz
    )
    network = plan.network_config(default_seed=expanded.seed, tick_hz=tick_hz)

    def sourced(key: str) -> list[tuple[Any, str, str]]:
        return [(x, _label(key, ORIGIN_SCENARIO), ORIGIN_SCENARIO) for x in getattr(file_plan, key)] + [
            (x, _label(key, ORIGIN_FLAG), ORIGIN_FLAG) for x in getattr(flag_plan, key)
        ]

    kills = sourced("kill")
    kill_random = None
    if plan.kill_random is not None:
        origin = origins["kill_random"]
        kill_random = (plan.kill_random, _label("kill_random", origin), origin)
        try:
            drawn = plan.kill_random.draw(expanded.n_agents, network.seed)
        except ValueError as err:
            raise ValueError(f"{kill_random[1]} {err}") from None
        kills += [(k, kill_random[1], origin) for k in drawn]
    kill_world = None
    if plan.kill_world is not None:
        origin = origins["kill_world"]
        kill_world = (plan.kill_world, _label("kill_world", origin), origin)
    return RunFaults(
        network=network,
        kills=kills,
        stops=sourced("stop"),
        kill_world=kill_world,
        kill_random=kill_random,
        partitions=[(label, origin) for _, label, origin in sourced("partitions")],
        origins=origins,
        file_plan=file_plan,
        flag_plan=flag_plan,
        ignored=block if args.no_scenario_faults and not block.empty else None,
    )


def fault_source_lines(run_faults: RunFaults, scenario_path: str) -> list[str]:
    """Where each fault of the run came from, for the output beside `swarm: faults: ...`."""
    lines = []
    flags_loss = [
        FAULT_FILE_KEYS[k][1] for k in LOSS_MODEL_KEYS if getattr(run_faults.flag_plan, k) is not None
    ]
    shown = []
    for key, text in run_faults.file_plan.items():
        note = ""
        if key not in FAULT_LIST_KEYS and run_faults.origins.get(key) != ORIGIN_SCENARIO:
            by = flags_loss if key in LOSS_MODEL_KEYS else [FAULT_FILE_KEYS[key][1]]
            note = f" (overridden by {' '.join(by)})"
        shown.append(f"{key} {text}{note}")
    if shown:
        lines.append(f"swarm: faults from the scenario file ({scenario_path}): {', '.join(shown)}")
    flags = [f"{FAULT_FILE_KEYS[key][1]} {text}" for key, text in run_faults.flag_plan.items()]
    if flags:
        lines.append(f"swarm: faults from flags: {', '.join(flags)}")
    if run_faults.ignored is not None:
        ignored = ", ".join(f"{key} {text}" for key, text in run_faults.ignored.items())
        lines.append(f"swarm: --no-scenario-faults: the scenario file's faults are not injected: {ignored}")
    return lines


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="launch/swarm.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--n", type=int, default=None, help="number of drones (default: the scenario's)")
    parser.add_argument(
        "--scenario", default=str(DEFAULT_SCENARIO), help="scenario YAML (default: %(default)s)"
    )
    add_planner_args(parser)  # agent/planners/settings.py: resolved in main(), passed to every agent
    parser.add_argument(
        "--agent-nice",
        type=int,
        default=None,
        metavar="N",
        help="start every agent N steps of CPU priority below the world (os.nice, 0-19), so that planning"
        " on shared cores does not delay the world's ticks (default: "
        f"{REAL_TIME_AGENT_NICE} in real time, 0 in sim time)",
    )
    parser.add_argument(
        "--plan-slots",
        default=None,
        metavar="N|auto|off",
        help="real time: each agent plans only while holding one of N slots shared by the machine's"
        " agents (auto: one per core), so that plans run to completion instead of sharing the cores"
        f" (agent/plan_slots.py; default: {REAL_TIME_PLAN_SLOTS} in real time, off in sim time)",
    )
    parser.add_argument(
        "--layer-routes",
        choices=LAYER_ROUTES,
        default="neighbours",
        help="learned: each agent receives the layer messages of the drones near it only (default), or of"
        " all drones (the scheme before issue 10, for benchmarks); comms/layer_routes.py",
    )
    parser.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    parser.add_argument("--sim-time", action="store_true", help="lockstep ticks (deterministic per seed)")
    parser.add_argument(
        "--rtf",
        default=None,
        metavar="X|auto",
        help="real time: run the world's clock at X times wall time (0.25 <= X <= 1; the agents still plan"
        " asynchronously and a late plan is still late), or 'auto': the fastest pace at which the"
        " agents answer 99 %% of scans in time, found during the run (world/pacing.py; default: 1)",
    )
    parser.add_argument("--timeout", type=float, default=None, help="mission timeout in sim seconds")
    parser.add_argument(
        "--tick-deadline",
        type=float,
        default=None,
        metavar="S",
        help="sim time: wall seconds the world waits for a tick's trajectories (default the world's, 10);"
        " with --loss every lost scan or traj costs one such wait",
    )
    parser.add_argument("--out", default=str(ROOT / "runs"), help="runs are written under this folder")
    parser.add_argument(
        "--listen",
        default=LOOPBACK_ANY_PORT,
        help="router endpoint (default: %(default)s, a free loopback port)",
    )
    parser.add_argument(
        "--kill",
        type=KillSpec.parse,
        action="append",
        default=[],
        metavar="ID@SECONDS",
        help="SIGKILL that agent at that sim time (repeatable)",
    )
    parser.add_argument(
        "--stop",
        type=StopSpec.parse,
        action="append",
        default=[],
        metavar="ID@SECONDS:DURATION",
        help="SIGSTOP that agent at that sim time and SIGCONT it DURATION wall seconds later (repeatable;"
        " a remote agent's host carries it out, told on swarm/launch/stops)",
    )
    parser.add_argument(
        "--kill-world",
        type=sim_seconds,
        default=None,
        metavar="SECONDS",
        help=f"SIGKILL the world at that sim time; every agent then exits by itself (within"
        f" {WORLD_LOSS_EXIT_BOUND_S:g} s, measured and recorded) and result.json holds what the launcher saw",
    )
    parser.add_argument(
        "--kill-random",
        type=KillRandomSpec.parse,
        default=None,
        metavar="FRACTION[@FROM:TO]",
        help="SIGKILL that fraction of the agents (rounded), drawn with the fault seed, each at a seeded"
        f" sim time in [FROM, TO] (default {KILL_RANDOM_WINDOW_S[0]:g}:{KILL_RANDOM_WINDOW_S[1]:g})",
    )
    parser.add_argument(
        "--remote-agents",
        type=RemoteSpec.parse,
        action="append",
        default=[],
        metavar="[NAME=]IDS",
        help="these agents (e.g. 8-15) run on another host: python launch/host.py there, with the host"
        " file this run writes (RUN/hosts/NAME.json); repeatable, one per host. The router must listen"
        " where that host reaches it (--listen tcp/0.0.0.0:7447)",
    )
    parser.add_argument(
        "--remote-timeout",
        type=float,
        default=REMOTE_TIMEOUT_S,
        metavar="S",
        help="wall seconds to wait for the remote agents' presence before tick 0 (default %(default)s)",
    )
    parser.add_argument("--grace", type=float, default=3.0, help="seconds between SIGTERM and SIGKILL")
    parser.add_argument("--quiet", action="store_true", help="no live progress line")
    parser.add_argument(
        "--viz",
        nargs="?",
        const="",
        default=None,
        metavar="FILE.rrd",
        help="open the 3D view (launch/viz.py, the optional rerun-sdk extra: pip install -e .[viz]) on"
        " the run: a native viewer, or with FILE.rrd a Rerun file to open later (headless machines)",
    )
    parser.add_argument(
        "--record",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=f"write every swarm/** message of the run into {RECORDING_NAME} in the run folder"
        " (comms/recording.py; replay: launch/replay.py, plots: launch/plot.py). On by default: on the"
        " 16-drone real-time run it changed no real-time figure beyond run-to-run noise"
        " (launch/realtime_bench.py); the file is about 0.5 MB a second there, more in a forest"
        " (comms/README.md). --no-record turns it off",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="no credentials and no access control: any process that reaches the router may publish on"
        " any key (agents are peers that talk directly, as before security). For experiments only",
    )
    parser.add_argument(
        "--no-fork-server",
        action="store_true",
        help="start each agent as a fresh interpreter, not forked from launch/zygote.py",
    )
    parser.add_argument(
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


class Progress:
    """Follows swarm/world/** to print a live line, to know the sim time for the faults, and to keep
    what the world said (its events, its last clock and poses) should it die before its result."""

    def __init__(self, bus: Bus) -> None:
        self.clock = bus.mailbox("clock", keys.WORLD_CLOCK)
        self.poses = bus.mailbox("poses", keys.WORLD_POSES)
        self.result_seen = threading.Event()
        self.events: list[dict] = []  # the world's events as they were published
        self._paces: list[tuple[float, float]] = []  # (wall s, sim s) at each line, for the live pace
        bus.subscribe("result", keys.WORLD_RESULT, lambda key, msg: self.result_seen.set())
        bus.subscribe("event", keys.WORLD_EVENTS, lambda key, msg: self.events.append(dict(msg)))

    def sim_time(self) -> float | None:
        msg = self.clock.get(keys.WORLD_CLOCK)
        return None if msg is None else float(msg["t"])

    def tick(self) -> int | None:
        msg = self.clock.get(keys.WORLD_CLOCK)
        return None if msg is None else int(msg["tick"])

    def line(self) -> str:
        clock, poses = self.clock.get(keys.WORLD_CLOCK), self.poses.get(keys.WORLD_POSES)
        if clock is None or poses is None:
            return "waiting for the world..."
        statuses = list(poses["statuses"])
        count = {s: statuses.count(s) for s in set(statuses)}
        return (
            f"tick {clock['tick']:5d}  t={clock['t']:6.2f}s  flying {count.get('flying', 0):3d}  "
            f"reached {count.get('reached', 0):3d}  collided {count.get('collided', 0):3d}  "
            f"killed/lost {count.get('killed', 0) + count.get('lost', 0):3d}{self._pace(float(clock['t']))}"
        )

    def _pace(self, t: float) -> str:
        """The clock's pace over the last few seconds of wall time (sim s per wall s), as text."""
        now = time.monotonic()
        self._paces = [p for p in self._paces if now - p[0] <= 3.0] + [(now, t)]
        (w0, t0), (w1, t1) = self._paces[0], self._paces[-1]
        return f"  pace {(t1 - t0) / (w1 - w0):4.2f}x" if w1 - w0 >= 1.0 else ""


def run_dir_for(out: str, scenario_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(out) / f"{stamp}-{scenario_name}"
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}-{k}"), k + 1
    path.mkdir(parents=True)
    return path


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # Validate everything before any process starts.
    try:
        scenario = load_scenario(args.scenario)
        expanded = expand(scenario, n_agents=args.n, seed=args.seed)
    except (ScenarioError, ValueError, OSError) as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 2
    n = expanded.n_agents
    try:
        # The flags alone first: their own mistakes are named by flag, as without a faults: block.
        faults_from_args(args, default_seed=expanded.seed, default_tick_hz=scenario.sensing.rate_hz)
        args.run_faults = resolve_faults(args, scenario, expanded)
    except ValueError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 2
    run_faults: RunFaults = args.run_faults
    faults = run_faults.network
    try:
        args.remote = remote_hosts(args.remote_agents, n)
    except ValueError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 2
    remote_ids = {k for ids in args.remote.values() for k in ids}
    if args.remote and not args.remote_timeout > 0:
        print(f"swarm: --remote-timeout must be positive seconds, got {args.remote_timeout}", file=sys.stderr)
        return 2
    if args.rtf is not None:
        try:
            PaceConfig.parse(args.rtf)
        except ValueError as err:
            print(f"swarm: {err}", file=sys.stderr)
            return 2
        if args.sim_time:
            print("swarm: --rtf serves real time only: sim time waits for every plan", file=sys.stderr)
            return 2
    if args.tick_deadline is not None and not args.tick_deadline > 0:
        print(f"swarm: --tick-deadline must be positive seconds, got {args.tick_deadline}", file=sys.stderr)
        return 2
    if args.agent_nice is not None and not 0 <= args.agent_nice <= 19:
        print(f"swarm: --agent-nice must be 0-19 (a lower priority), got {args.agent_nice}", file=sys.stderr)
        return 2
    for flag, ids in (
        *((label, (spec.agent,)) for spec, label, _ in run_faults.kills),
        *((label, (spec.agent,)) for spec, label, _ in run_faults.stops),
        *((label, p.agents) for p, (label, _) in zip(faults.partitions, run_faults.partitions, strict=True)),
    ):
        if max(ids) >= n:
            print(f"swarm: {flag} names agent {max(ids)}: there are only agents 0..{n - 1}", file=sys.stderr)
            return 2
    args.agent_nice = agent_priority(args.agent_nice, args.sim_time)
    try:
        args.plan_slots = plan_slot_setting(args.plan_slots, args.sim_time)
        drone = DroneConfig.from_scenario(scenario)
        planner = settings_from_args(args, drone, args.sim_time, say=lambda note: print(f"swarm: {note}"))
    except ValueError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 2
    print(f"swarm: {planner.describe()}")

    if args.viz is not None and importlib.util.find_spec("rerun") is None:
        print("swarm: --viz needs the optional viewer: pip install -e .[viz] (rerun-sdk)", file=sys.stderr)
        return 2

    run_dir = run_dir_for(args.out, scenario.name)
    try:
        security = None if args.insecure else RunSecurity.mint(run_dir, n, args.remote)
    except SecurityError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 1
    group = ProcessGroup(run_dir / "logs")
    interrupted = threading.Event()
    aborted = False
    recorder: Recorder | None = None
    recording: dict | None = None
    viewer: subprocess.Popen | None = None
    outcome = Outcome()
    host_files: dict[str, Path] = {}  # remote host -> its host file (--remote-agents)
    previous = {
        sig: signal.signal(sig, lambda *_: interrupted.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        with Router(listen=args.listen, settings=security.router_settings() if security else None) as router:
            monitor_config = write_access(router.endpoint, run_dir, security)
            print(
                f"swarm: router at {router.endpoint}  "
                f"(attach: python launch/monitor.py --config {monitor_config})"
            )
            if security is not None:
                print(
                    f"swarm: secured: per-run credentials in {security.secrets_dir} and {monitor_config}"
                    " (subscribe-only), router ACL on, every process a Zenoh client of the router"
                )
            else:
                print(
                    "swarm: --insecure: no authentication and no access control; anyone who reaches "
                    f"{router.endpoint} may publish on any swarm/** key (agents are peers)"
                )
            print(
                f"swarm: {n} agents, scenario {scenario.name}, seed {expanded.seed}, "
                f"{'sim time' if args.sim_time else 'real time'}; run folder {run_dir}"
            )
            print(f"swarm: faults: {faults.describe()}")
            for line in fault_source_lines(run_faults, args.scenario):
                print(line)
            host_files = write_host_files(
                run_dir, router, security, args, scenario, expanded, faults, planner
            )
            if run_faults.kill_random is not None:
                spec, label, _ = run_faults.kill_random
                drawn = ", ".join(
                    f"{k.agent} at {k.at_s:g} s" for k, lb, _ in run_faults.kills if lb == label
                )
                print(f"swarm: {label} {spec.fraction:g}: agents {drawn} (seed {faults.seed})")
            launcher_opts = session_options(router.endpoint, security, LAUNCHER_USER)
            # Subscribed before any other process starts, so the recording misses nothing.
            metadata = run_metadata(args, scenario, expanded, planner.planner)
            recorder = Recorder(launcher_opts, run_dir / RECORDING_NAME, metadata) if args.record else None
            # The viewer subscribes like any monitor, before the world starts, so it misses nothing.
            viewer = start_viewer(args.viz, monitor_config, run_dir, args.scenario)
            world_argv = [
                sys.executable,
                "-m",
                "world",
                "--scenario",
                str(args.scenario),
                *session_options(router.endpoint, security, WORLD_USER, faults).to_argv(),
                "--n",
                str(n),
                "--seed",
                str(expanded.seed),
                "--planner",
                planner.planner,
                "--result",
                str(run_dir / "world_result.json"),
            ]
            if args.sim_time:
                world_argv.append("--sim-time")
            elif args.rtf is not None:
                world_argv += ["--rtf", args.rtf]
            if args.timeout is not None:
                world_argv += ["--timeout", str(args.timeout)]
            if args.tick_deadline is not None:
                world_argv += ["--tick-deadline", str(args.tick_deadline)]
            if args.remote:
                # The launcher gives up on remote hosts first, with an error naming them: the world
                # must not start without them before that.
                world_argv += ["--startup-timeout", str(args.remote_timeout + 60.0)]
            env = child_environment()
            if use_fork_server(args, planner.planner):
                # Importing (torch: seconds) overlaps with the world's start-up.
                group.start_fork_server(planner=planner.planner, grace_s=args.grace, env=env)
            world = group.spawn("world", world_argv, env)
            for i in range(n):
                if i in remote_ids:
                    continue  # its host's launcher starts it (launch/host.py)
                session = session_options(router.endpoint, security, agent_user(i), faults).to_argv()
                argv = agent_argv(i, args.scenario, session, run_dir, planner, process_flags(args))
                group.spawn_agent(f"agent-{i}", argv, env)
            try:
                with Bus(launcher_opts, name="launcher") as bus:
                    if args.remote and not wait_for_remote(bus, world, args, host_files, interrupted):
                        outcome.aborted = True
                    else:
                        outcome = supervise(bus, group, world, args, interrupted)
                    aborted = outcome.aborted
            finally:
                if recorder is not None:
                    ended_early = aborted or interrupted.is_set() or outcome.world_killed is not None
                    recording = close_recorder(recorder, wait=not ended_early)
    finally:
        if recorder is not None and recording is None:  # a start-up failure: still finish the file
            recorder.close()
        group.stop_all(grace_s=args.grace)
        stop_viewer(viewer, args.grace)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return finish(
        run_dir,
        group,
        interrupted.is_set(),
        aborted,
        recording,
        secured=security is not None,
        faults=faults,
        outcome=outcome,
        run_faults=run_faults,
        partial=lambda: partial_result(scenario, expanded, args, outcome, planner.planner),
        hosts=hosts_entry(args, n, host_files),
    )


def start_viewer(
    viz: str | None, monitor_config: Path, run_dir: Path, scenario: str
) -> subprocess.Popen | None:
    """launch/viz.py on the run with the monitor's subscribe-only credentials (a native viewer, or an
    .rrd file); its log goes to RUN/logs/viz.log. It ends by itself when the world publishes its result."""
    if viz is None:
        return None
    sink = ["--save", viz] if viz else ["--spawn"]
    argv = [sys.executable, str(ROOT / "launch" / "viz.py"), "--config", str(monitor_config)]
    argv += ["--scenario", str(scenario), *sink]
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "logs" / "viz.log"
    with open(log_path, "ab") as log:
        viewer = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + VIEWER_START_S
    while viewer.poll() is None and time.monotonic() < deadline:
        if SUBSCRIBED_LINE in log_path.read_text(errors="replace"):
            break
        time.sleep(0.1)
    else:
        # It died or is slow to start: the run goes on without waiting (the log says why).
        print(f"swarm: the 3D view has not subscribed within {VIEWER_START_S:g} s; see {log_path}")
    sink_name = f"file {viz}" if viz else "a native viewer"
    print(f"swarm: 3D view: {sink_name} (log {log_path})")
    return viewer


def stop_viewer(viewer: subprocess.Popen | None, grace_s: float) -> None:
    """Give the viewer time to write what it holds, then stop it; its failure never fails the run."""
    if viewer is None:
        return
    try:
        viewer.wait(timeout=max(grace_s, 5.0))
    except subprocess.TimeoutExpired:
        viewer.terminate()
        try:
            viewer.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            viewer.kill()
    if viewer.returncode not in (0, None):
        print(f"swarm: the 3D view exited with code {viewer.returncode} (see logs/viz.log)", file=sys.stderr)


def announce_kill(bus: Bus, t: float, agent: int, detail: str) -> None:
    """The kill notice on swarm/launch/kills: the world records a kill rather than a loss, and a remote
    agent's host (launch/host.py) carries the kill out."""
    bus.publish(
        "event",
        keys.LAUNCH_KILLS,
        {
            "tick": -1,
            "t": t,
            "kind": "killed",
            "agent": agent,
            "partner": "",
            "detail": f"launch/swarm.py {detail}",
        },
    )


def announce_stop(bus: Bus, t: float, tick: int, agent: int, duration_s: float, detail: str) -> None:
    """The stop notice on swarm/launch/stops: a remote agent's host (launch/host.py) SIGSTOPs it and
    SIGCONTs it duration_s wall seconds later (this launcher cannot signal a process on another host)."""
    bus.publish(
        "stop",
        keys.LAUNCH_STOPS,
        {
            "tick": tick,
            "t": t,
            "agent": agent,
            "duration_s": duration_s,
            "detail": f"launch/swarm.py {detail}",
        },
    )


def process_flags(args: argparse.Namespace) -> list[str]:
    """The process flags every agent of the run gets (beside its id, scenario, session, stats file and
    planner settings: launch/processes.py agent_argv), here and in the host files of remote hosts."""
    flags: list[str] = []
    if args.agent_nice:
        flags += ["--nice", str(args.agent_nice)]
    if args.plan_slots != "off":
        flags += ["--plan-slots", args.plan_slots]
    if args.layer_routes != "neighbours":
        flags += ["--layer-routes", args.layer_routes]
    if args.sim_time:
        flags.append("--sim-time")
        if args.tick_deadline is not None and args.tick_deadline < 2 * NodeConfig.neighbour_wait_s:
            # An agent must give up on a lost neighbour message before the world gives up on its
            # trajectory, or one lost layer message costs it the tick (and its drone flies a stale plan).
            flags += ["--neighbour-wait-s", f"{args.tick_deadline / 2:g}"]
    return flags


def write_host_files(
    run_dir: Path,
    router: Router,
    security: RunSecurity | None,
    args: argparse.Namespace,
    scenario: Any,
    expanded: Any,
    faults: FaultConfig,
    planner: PlannerSettings,
) -> dict[str, Path]:
    """RUN/hosts/<name>.json per remote host (0600): all that host needs (comms/security.py
    HostCredentials: the run's planner settings as agent flags among it), and the command to run
    there, printed."""
    files: dict[str, Path] = {}
    if not args.remote:
        return files
    run = {
        "scenario_name": scenario.name,
        "scenario_file": Path(args.scenario).name,
        "scenario_yaml": Path(args.scenario).read_text(),
        "seed": expanded.seed,
        "n_agents": expanded.n_agents,
        "planner": planner.planner,
        "planner_argv": planner.to_argv(),
        "agent_flags": process_flags(args),
        "fault_argv": faults.to_argv(),
        "sim_time": bool(args.sim_time),
    }
    if router.endpoint.split("/", 1)[-1].startswith(("127.", "localhost", "[::1]")):
        print(
            f"swarm: the router listens on loopback ({router.endpoint}): only hosts on this machine reach"
            " it (--listen tcp/0.0.0.0:7447 for other machines)"
        )
    for name, ids in args.remote.items():
        if security is not None:
            creds = security.host_credentials(name, router.endpoint, router.zid, run)
        else:
            creds = HostCredentials(name, ids, router.endpoint, router.zid, None, {}, run)
        path = creds.write(run_dir / HOSTS_DIR / f"{name}.json")
        files[name] = path
        print(
            f"swarm: remote host {name!r}: agents {format_ranges(ids)}: copy {path} there and run"
            f" python launch/host.py --connect {router.endpoint} --agents {format_ranges(ids)}"
            f" --credentials {path.name}"
        )
    return files


def wait_for_remote(
    bus: Bus, world: Any, args: argparse.Namespace, host_files: dict[str, Path], interrupted: threading.Event
) -> bool:
    """Until every remote agent's presence is seen (True), or --remote-timeout, the world's death or
    Ctrl-C (False, with an error naming the hosts still missing)."""
    bus.watch_presence(keys.ALL_PRESENCE)
    deadline = time.monotonic() + args.remote_timeout
    missing: dict[str, set[int]] = {}
    last_print = 0.0
    while not interrupted.is_set() and world.alive():
        present = keys.agent_ids(bus.alive())
        missing = {h: set(ids) - present for h, ids in args.remote.items() if set(ids) - present}
        if not missing:
            where = ", ".join(f"{h}: {format_ranges(ids)}" for h, ids in args.remote.items())
            print(f"swarm: remote agents present ({where})")
            return True
        now = time.monotonic()
        if now > deadline:
            break
        if not args.quiet and now - last_print > 5.0:
            waited = now - deadline + args.remote_timeout
            print(f"swarm: waiting for remote agents ({waited:.0f} s of {args.remote_timeout:g})")
            last_print = now
        time.sleep(0.05)
    if interrupted.is_set():
        return False
    if not world.alive():
        print(
            f"swarm: the world exited with {world.exit_code} while waiting for the remote agents",
            file=sys.stderr,
        )
        return False
    for host, ids in missing.items():
        print(
            f"swarm: remote host {host!r}: agents {format_ranges(ids)} not present after"
            f" {args.remote_timeout:g} s: run python launch/host.py --connect ENDPOINT --agents"
            f" {format_ranges(args.remote[host])} --credentials {host_files[host].name} on that host"
            f" (its host file: {host_files[host]})",
            file=sys.stderr,
        )
    return False


def hosts_entry(args: argparse.Namespace, n: int, host_files: dict[str, Path] | None = None) -> dict:
    """result.json's `hosts`: which host ran which agents (the launcher's own host is 'local')."""
    remote = getattr(args, "remote", {}) or {}
    remote_ids = {k for ids in remote.values() for k in ids}
    local = [k for k in range(n) if k not in remote_ids]
    hosts = {LOCAL_HOST: {"hostname": socket.gethostname(), "agents": local}}
    for name, ids in remote.items():
        hosts[name] = {"agents": list(ids), "router_user": None if args.insecure else host_user(name)}
        if host_files and name in host_files:
            hosts[name]["host_file"] = str(host_files[name].relative_to(host_files[name].parents[1]))
    return hosts


def write_access(endpoint: str, run_dir: Path, security: RunSecurity | None) -> Path:
    """Write the run's client configs (the processes' own, and monitor.json5); returns monitor.json5's
    path. An --insecure run's monitor.json5 holds the endpoint only."""
    if security is not None:
        security.write_client_configs(endpoint)
        return security.monitor_config_path
    note = "Client config for this --insecure run's router (no credentials): launch/monitor.py --config"
    return write_client_config(run_dir / MONITOR_CONFIG_NAME, endpoint, None, None, note)


def session_options(
    endpoint: str, security: RunSecurity | None, user: str, faults: FaultConfig | None = None
) -> ZenohOptions:
    """How a process of the run joins it: a client with `user`'s credentials file, or (--insecure) a peer
    connected to the router. The lease is the default either way; `faults` (comms/faults.py) are what
    the process's Bus does to what it receives (the launcher's own sessions get none)."""
    faults = faults or FaultConfig()
    if security is None:
        return ZenohOptions(connect=[endpoint], faults=faults)
    # Flags only repeat the file (the config file names mode and endpoint as well).
    return ZenohOptions(
        connect=[endpoint], config_path=str(security.config_path(user)), mode="client", faults=faults
    )


def scenario_file_label(path: str) -> str:
    """A scenario file as a recording names it: relative to the project when inside it (the recording
    then opens on any checkout), else as given."""
    resolved = Path(path).resolve()
    return str(resolved.relative_to(ROOT)) if resolved.is_relative_to(ROOT) else str(path)


def run_metadata(args: argparse.Namespace, scenario: object, expanded: object, planner: str) -> dict:
    """What a recording says about its run (its `run` metadata record): enough for launch/plot.py."""
    return {
        "scenario": scenario.name,  # type: ignore[attr-defined]
        "seed": expanded.seed,  # type: ignore[attr-defined]
        "n_agents": expanded.n_agents,  # type: ignore[attr-defined]
        "planner": planner,
        "mode": "sim_time" if args.sim_time else "real_time",
        "radius": float(scenario.limits.radius),  # type: ignore[attr-defined]
        "sensing_range": float(scenario.sensing.range),  # type: ignore[attr-defined]
        "scenario_file": scenario_file_label(args.scenario),
        "kills": [{"agent": k.agent, "at_s": k.at_s} for k, _, _ in args.run_faults.kills],
        "stops": [
            {"agent": s.agent, "at_s": s.at_s, "duration_s": s.duration_s}
            for s, _, _ in args.run_faults.stops
        ],
        "kill_world_s": None if args.run_faults.kill_world is None else args.run_faults.kill_world[0],
        "faults": args.run_faults.network.as_dict(),
        "argv": sys.argv[1:],
    }


def close_recorder(recorder: Recorder, wait: bool) -> dict:
    """Finish the recording (after the world's result reached it, unless the run ended early) and
    return what result.json says of it."""
    if wait and not recorder.wait_for(keys.WORLD_RESULT, RESULT_WAIT_S):
        print(f"swarm: the recorder did not see the world's result within {RESULT_WAIT_S} s", file=sys.stderr)
    recorder.close()
    return {
        "file": recorder.path.name,
        "bytes": recorder.path.stat().st_size,
        "messages": sum(recorder.writer.counts.values()),
        "by_class": recorder.counts_by_class(),
    }


def agent_priority(value: int | None, sim_time: bool) -> int:
    """--agent-nice as given, or its default: REAL_TIME_AGENT_NICE in real time, 0 in sim time (the
    world waits for every answer there, so nothing is gained by ranking the processes)."""
    if value is not None:
        return value
    return 0 if sim_time else REAL_TIME_AGENT_NICE


def plan_slot_setting(value: str | None, sim_time: bool) -> str:
    """--plan-slots as given ("off", "auto" or a count >= 1), or REAL_TIME_PLAN_SLOTS in real time and
    "off" in sim time. ValueError for a bad value, or slots asked for in sim time."""
    if value is None:
        return "off" if sim_time else REAL_TIME_PLAN_SLOTS
    value = value.strip().lower()
    parse_plan_slots(value)  # refuses a bad value here, before any process starts
    if sim_time and value != "off":
        raise ValueError("--plan-slots serves real time only: in sim time the world waits for every plan")
    return value


def use_fork_server(args: argparse.Namespace, planner: str) -> bool:
    """Agents fork from launch/zygote.py unless --no-fork-server: they share its imports' pages.
    Measured, 16 agents in sim time on a 2-core box: learned 192 -> 45 MiB PSS per agent (50 with
    the zygote's share) and 23 -> 3 s to tick 0; direct 56 -> 20 MiB and 5 -> 1 s."""
    return not args.no_fork_server and planner in FORKABLE_PLANNERS


@dataclass
class Outcome:
    """What supervise() saw: whether the run was aborted, the faults it injected (in order), and, if it
    killed the world, that fault's entry and what the world had said until then."""

    aborted: bool = False
    faults: list[dict[str, Any]] = field(default_factory=list)
    world_killed: dict[str, Any] | None = None
    world_events: list[dict] = field(default_factory=list)
    last_clock: dict | None = None
    last_poses: dict | None = None


@dataclass(frozen=True)
class _Action:
    at_s: float
    kind: str  # "kill" | "stop" | "kill_world"
    agent: int | None = None
    duration_s: float = 0.0
    detail: str = ""  # the flag, or the scenario's faults: key, that asked for it
    origin: str = ORIGIN_FLAG


def _schedule(args: argparse.Namespace) -> list[_Action]:
    run_faults: RunFaults = args.run_faults
    actions = [_Action(k.at_s, "kill", k.agent, detail=lb, origin=o) for k, lb, o in run_faults.kills]
    actions += [_Action(s.at_s, "stop", s.agent, s.duration_s, lb, o) for s, lb, o in run_faults.stops]
    if run_faults.kill_world is not None:
        at_s, label, origin = run_faults.kill_world
        actions.append(_Action(at_s, "kill_world", detail=label, origin=origin))
    return sorted(actions, key=lambda a: a.at_s)  # stable: the order given breaks ties


def supervise(
    bus: Bus, group: ProcessGroup, world, args: argparse.Namespace, interrupted: threading.Event
) -> Outcome:
    """Follow the run until the world exits or Ctrl-C, injecting the process faults on the way."""
    progress = Progress(bus)
    outcome = Outcome()
    pending = _schedule(args)
    # (time.monotonic() due, agent, label, origin, host) per SIGCONT; host None: this launcher's own agent,
    # else the remote host whose launcher sends it (launch/host.py), recorded here when it is due.
    resumes: list[tuple[float, int, str, str, str | None]] = []
    last_print = 0.0

    def record(kind: str, agent: int | None, **detail: Any) -> dict[str, Any]:
        # Process faults carry the wall clock (time.time()) too: what agents' stats are measured against.
        entry = {"kind": kind, "t": progress.sim_time(), "tick": progress.tick(), "agent": agent, **detail}
        entry["wall"] = time.time()
        outcome.faults.append(entry)
        who = "the world" if agent is None else f"agent {agent}"
        print(f"\nswarm: fault {kind} {who} at sim t={entry['t']:.2f}s ({detail.get('detail', '')})")
        return entry

    def resume(agent: int, label: str, origin: str, host: str | None, note: str = "") -> None:
        if host is None:
            group.resume(f"agent-{agent}")
            record("cont", agent, detail=f"{label}: SIGCONT{note}", origin=origin)
        else:
            # Its host resumes it on its own clock (and at its shutdown): its host_result.json says when.
            record("cont", agent, host=host, detail=f"{label}: SIGCONT by host {host}{note}", origin=origin)

    def resume_due(now: float) -> None:
        for entry in [r for r in resumes if r[0] <= now]:
            resumes.remove(entry)
            resume(*entry[1:])

    while world.alive() and not interrupted.is_set():
        t = progress.sim_time()
        if t is None:
            failed = [c for c in group.children.values() if c.name.startswith("agent-") and not c.alive()]
            if failed:
                # An agent that dies before the first tick would leave the world waiting for it.
                failed[0].wait(timeout_s=2.0)  # so that its exit code is known
                log_path = failed[0].log_path
                tail = log_path.read_text(errors="replace").strip().splitlines()[-5:] if log_path else []
                print(
                    f"swarm: {failed[0].name} exited with {failed[0].exit_code} before the run started:",
                    file=sys.stderr,
                )
                print("\n".join("  " + line for line in tail), file=sys.stderr)
                outcome.aborted = True
                return outcome
        resume_due(time.monotonic())
        while pending and t is not None and t >= pending[0].at_s:
            action = pending.pop(0)
            if action.kind == "kill_world":
                outcome.world_killed = record(
                    "kill_world", None, at_s=action.at_s, detail=action.detail, origin=action.origin
                )
                outcome.last_clock = progress.clock.get(keys.WORLD_CLOCK)
                outcome.last_poses = progress.poses.get(keys.WORLD_POSES)
                group.kill("world")
                outcome.world_killed["agents_exit_s"] = _wait_for_agents_to_exit(group, resume_due)
                outcome.world_killed["bound_s"] = WORLD_LOSS_EXIT_BOUND_S
                outcome.world_events = list(progress.events)
                return outcome
            name = f"agent-{action.agent}"
            host = next((h for h, ids in getattr(args, "remote", {}).items() if action.agent in ids), None)
            if host is not None:
                # Its host's launcher carries the fault out when it sees the notice (launch/host.py).
                if keys.presence(action.agent) not in bus.alive():
                    continue
                if action.kind == "stop":
                    # Recorded first: its `wall` is just before the notice, as a local stop's is just
                    # before the signal.
                    record(
                        "stop",
                        action.agent,
                        at_s=action.at_s,
                        duration_s=action.duration_s,
                        host=host,
                        detail=f"{action.detail}: SIGSTOP for {action.duration_s:g} s by host {host}",
                        origin=action.origin,
                    )
                    tick = progress.tick() or 0
                    announce_stop(bus, t, tick, action.agent, action.duration_s, action.detail)
                    due = time.monotonic() + action.duration_s
                    resumes.append((due, action.agent, action.detail, action.origin, host))
                    continue
                announce_kill(bus, t, action.agent, action.detail)
                detail = f"{action.detail}: SIGKILL by host {host}"
                record("kill", action.agent, at_s=action.at_s, host=host, detail=detail, origin=action.origin)
                continue
            if not group.children[name].alive():
                continue
            if action.kind == "kill":
                # Tell the world first, so it records a kill rather than a loss.
                announce_kill(bus, t, action.agent, action.detail)
                record(
                    "kill",
                    action.agent,
                    at_s=action.at_s,
                    detail=f"{action.detail}: SIGKILL",
                    origin=action.origin,
                )
                group.kill(name)
            elif action.kind == "stop":
                record(
                    "stop",
                    action.agent,
                    at_s=action.at_s,
                    duration_s=action.duration_s,
                    detail=f"{action.detail}: SIGSTOP for {action.duration_s:g} s",
                    origin=action.origin,
                )
                group.pause(name)
                resumes.append(
                    (time.monotonic() + action.duration_s, action.agent, action.detail, action.origin, None)
                )
        now = time.monotonic()
        if not args.quiet and now - last_print > 0.5:
            print("\r" + progress.line(), end="", flush=True)
            last_print = now
        time.sleep(0.02)
    # The run ended with agents still stopped: resume them, so that they stop cleanly (a remote host
    # resumes its own as its launcher shuts down).
    for _, agent, label, origin, host in resumes:
        resume(agent, label, origin, host, " (the run ended first)")
    if not args.quiet:
        print("\r" + progress.line())
    return outcome


def _wait_for_agents_to_exit(group: ProcessGroup, resume_due: Any) -> dict[str, float | None]:
    """After the world's SIGKILL: wall seconds until each live agent exited by itself (None: not within
    WORLD_LOSS_EXIT_WAIT_S; stop_all then stops it). Paused agents are resumed when due."""
    killed_at = time.monotonic()
    live = {c.name: c for c in group.children.values() if c.name.startswith("agent-") and c.alive()}
    exits: dict[str, float | None] = dict.fromkeys(live)
    while live and time.monotonic() - killed_at < WORLD_LOSS_EXIT_WAIT_S:
        now = time.monotonic()
        resume_due(now)
        for name in [n for n, c in live.items() if not c.alive()]:
            exits[name] = round(now - killed_at, 4)
            del live[name]
        time.sleep(0.005)
    slowest = max((v for v in exits.values() if v is not None), default=0.0)
    late = sorted(n for n, v in exits.items() if v is None or v > WORLD_LOSS_EXIT_BOUND_S)
    print(
        f"swarm: the world is dead: {len(exits) - len(live)}/{len(exits)} agents exited by themselves,"
        f" slowest after {slowest:.2f} s (bound {WORLD_LOSS_EXIT_BOUND_S:g} s)"
        + (f"; late or still running: {', '.join(late)}" if late else "")
    )
    return {name.removeprefix("agent-"): v for name, v in exits.items()}


def partial_result(
    scenario: Any, expanded: Any, args: argparse.Namespace, outcome: Outcome, planner: str
) -> dict:
    """The result of a run whose world was killed (--kill-world): what the launcher saw of
    swarm/world/** until then (the last poses' statuses, the events), in the result file's shape."""
    n = expanded.n_agents
    poses, clock, events = outcome.last_poses, outcome.last_clock, outcome.world_events
    statuses = [str(x) for x in poses["statuses"]] if poses is not None else ["flying"] * n
    reached_t = {e["agent"]: e["t"] for e in events if e["kind"] == "reached"}
    killed = {
        e["agent"]: {"reason": e["kind"], "t": e["t"]} for e in events if e["kind"] in ("killed", "lost")
    }
    collisions: dict[int, list[dict]] = {}
    for e in events:
        if e["kind"] == "collision":
            collisions.setdefault(e["agent"], []).append(
                {"t": e["t"], "with": e["partner"], "detail": e["detail"]}
            )
    agents = [
        {
            "id": i,
            "status": statuses[i],
            "reached": statuses[i] == "reached",
            "travel_time_s": reached_t.get(i),
            "collided": bool(collisions.get(i)),
            "collisions": collisions.get(i, []),
            "margin_breaches": sum(1 for e in events if e["kind"] == "breach" and e["agent"] == i),
            "killed": killed.get(i),
        }
        for i in range(n)
    ]
    reached = [a["travel_time_s"] for a in agents if a["reached"] and a["travel_time_s"] is not None]
    return {
        "schema_version": RESULT_SCHEMA_VERSION,
        "scenario": scenario.name,
        "seed": expanded.seed,
        "planner": planner,
        "dynamics": scenario.dynamics,
        "n_agents": n,
        "success": False,
        "t_end": float(clock["t"]) if clock is not None else 0.0,
        "ticks": int(clock["tick"]) if clock is not None else 0,
        "timeout_s": scenario.timeout_s,
        "status_counts": dict(Counter(statuses)),
        "mean_travel_time_s": sum(reached) / len(reached) if reached else None,
        "agents": agents,
        "mode": "sim_time" if args.sim_time else "real_time",
        "answers": {},
        "completed": False,
        "partial": "the world was killed (--kill-world): what the launcher saw of swarm/world/** until then",
        "events": [dict(e) for e in events],
        "measurements": {},
    }


def partition_faults(
    faults: FaultConfig, t_end: float, sources: list[Sourced] | None = None
) -> list[dict[str, Any]]:
    """Each partition that took effect before the run ended, and its end if that came too: at their
    scheduled times, since receivers apply them by the tick each message claims. `sources`: each
    partition's (label, origin), default the flag."""
    out: list[dict[str, Any]] = []
    hz = faults.tick_hz or 1.0
    sources = sources or [("--partition", ORIGIN_FLAG)] * len(faults.partitions)
    for p, (label, origin) in zip(faults.partitions, sources, strict=True):
        common = {
            "agent": None,
            "groups": [sorted(g) for g in p.groups],
            "detail": f"{label} {p.to_text()}",
            "origin": origin,
        }
        if p.start_s <= t_end + 1e-9:
            tick = math.ceil(p.start_s * hz - 1e-9)
            out.append(
                {"kind": "partition", "t": p.start_s, "tick": tick, **common, "duration_s": p.duration_s}
            )
        if p.end_s <= t_end + 1e-9:
            out.append({"kind": "heal", "t": p.end_s, "tick": math.ceil(p.end_s * hz - 1e-9), **common})
    return out


def timeline(world_events: list[dict], faults: list[dict]) -> list[dict]:
    """The run's one history: the faults injected and the world's events, by sim time (a fault
    before the world's events of the same time: cause before effect)."""
    tagged = [{"source": "faults", **f} for f in faults] + [{"source": "world", **e} for e in world_events]
    return sorted(tagged, key=lambda e: math.inf if e.get("t") is None else e["t"])


def finish(
    run_dir: Path,
    group: ProcessGroup,
    interrupted: bool,
    aborted: bool = False,
    recording: dict | None = None,
    secured: bool = False,
    faults: FaultConfig | None = None,
    outcome: Outcome | None = None,
    partial: Any = None,
    hosts: dict[str, dict] | None = None,
    run_faults: RunFaults | None = None,
) -> int:
    """Merge the world's result with the processes, the agents' own stats and the faults injected into
    result.json. Exit code: 0 for a run that went to its end (or to the world's kill, when asked), 1
    if aborted or the world failed, 130 on Ctrl-C (whatever result the world wrote is kept in every
    case)."""
    faults = faults or FaultConfig()
    outcome = outcome or Outcome()
    world_result = run_dir / "world_result.json"
    world_killed = outcome.world_killed is not None and not world_result.exists()
    if world_killed and partial is not None:
        write_result(world_result, partial())
    if not world_result.exists():
        reason = "interrupted" if interrupted else f"the world exited with {group.exit_codes().get('world')}"
        print(f"swarm: no result ({reason}); logs in {run_dir / 'logs'}", file=sys.stderr)
        tail = (run_dir / "logs" / "world.log").read_text(errors="replace").splitlines()[-15:]
        if tail:
            print("\n".join("  world.log: " + line for line in tail), file=sys.stderr)
        return 130 if interrupted else 1
    result = json.loads(world_result.read_text())
    agent_stats = {}
    for path in sorted((run_dir / "agents").glob("*.json")):
        agent_stats[path.stem] = json.loads(path.read_text())
    result["processes"] = {
        name: {"pid": c.pid, "exit_code": c.exit_code, "killed_on_purpose": c.killed_on_purpose}
        for name, c in group.children.items()
    }
    result["measurements"]["agents"] = agent_stats
    # Which host ran each agent (several hosts: launch/host.py); a remote agent's own stats stay on its
    # host (its host_result.json).
    if hosts is not None:
        result["hosts"] = hosts
        where = {k: name for name, h in hosts.items() for k in h["agents"]}
        for agent in result.get("agents", []):
            agent["host"] = where.get(agent["id"], LOCAL_HOST)
    # How the processes were connected (comms/security.py): secured runs are clients behind the ACL.
    result["zenoh"] = {"secured": secured, "mode": "client" if secured else "peer"}
    if recording is not None:
        result["measurements"]["recording"] = recording
    # The faults asked for (comms/faults.py); what they did is in each process's messages counters.
    result["measurements"]["faults"] = faults.as_dict()
    if run_faults is not None:  # where each setting came from: the scenario's faults: block or a flag
        result["measurements"]["faults"]["origins"] = dict(run_faults.origins)
    # The faults injected (process faults as they happened, partitions as scheduled), and with the
    # world's events the run's one timeline.
    sources = run_faults.partitions if run_faults is not None else None
    injected = sorted(
        outcome.faults + partition_faults(faults, result["t_end"], sources),
        key=lambda f: math.inf if f.get("t") is None else f["t"],
    )
    result["faults"] = injected
    result["timeline"] = timeline(result.get("events", []), injected)
    write_result(run_dir / "result.json", result)
    world_result.unlink()
    print_summary(result, run_dir / "result.json")
    if world_killed:
        print("swarm: the world was killed on purpose (--kill-world): partial result written")
    if aborted or interrupted:
        print(
            f"swarm: the run was {'aborted' if aborted else 'interrupted'} before its end; "
            "partial result kept"
        )
        return 1 if aborted else 130
    return 0


# Real time: below these answered-in-time fractions the summary says the agents fell behind.
BEHIND_MIN, BEHIND_MEAN = 0.97, 0.99


def headroom_line(result: dict, worst: float, mean: float) -> str:
    """How much of the machine the run's processes used, and whether the agents kept up with real time."""
    m = result["measurements"]
    agents = [a for a in m.get("agents", {}).values() if a.get("cpu_s") and a.get("wall_s")]
    agents_cpu = sum(a["cpu_s"] / a["wall_s"] for a in agents)
    world_cpu = m["cpu_s"] / m["wall_s"] if m.get("cpu_s") and m.get("wall_s") else 0.0
    used = (
        f"CPU: {len(agents)} agents {agents_cpu:.1f} cores, the world {world_cpu:.1f},"
        f" of the machine's {os.cpu_count() or 1}"
    )
    rtf = m.get("real_time_factor") or {}
    achieved = rtf.get("achieved")
    clock = "real time" if rtf.get("setting", "1") == "1" else f"the clock (--rtf {rtf['setting']})"
    pace = f"; the clock ran at {achieved:.2f}x real time" if achieved else ""
    if worst < BEHIND_MIN or mean < BEHIND_MEAN:
        return (
            f"swarm: the agents FELL BEHIND {clock} (answered in time min {worst:.0%}, mean {mean:.0%}"
            f"{pace}); {used}: --rtf auto, fewer drones, --sim-time, or a bigger machine"
        )
    return f"swarm: {clock} kept (answered in time min {worst:.0%}, mean {mean:.0%}{pace}); {used}"


def age_line(ages: dict) -> str:
    """How old the flown trajectories were (world/node.py's commit_age_ticks): what a drone flies."""
    counts = {int(age): n for age, n in ages["counts"].items()}
    total = sum(counts.values())
    within_one = sum(n for age, n in counts.items() if age <= 1) / total
    return (
        f"swarm: the world took {total} trajectories, their scans {ages['mean']:.2f} ticks older than the"
        f" tick flown on average (0: in time); {within_one:.0%} at most one tick old"
    )


def print_summary(result: dict, path: Path) -> None:
    agents = result["agents"]
    reached = sum(a["reached"] for a in agents)
    collided = sum(a["collided"] for a in agents)
    travel = "n/a" if result["mean_travel_time_s"] is None else f"{result['mean_travel_time_s']:.2f}s"
    print(
        f"swarm: {'SUCCESS' if result['success'] else 'FAILURE'}: {reached}/{len(agents)} reached, "
        f"{collided} collided, t_end {result['t_end']:.2f}s, mean travel time {travel}"
    )
    answers = result.get("answers", {})
    if answers:
        fractions = [a["answered"] / max(1, a["asked"]) for a in answers.values()]
        worst, mean = min(fractions), sum(fractions) / len(fractions)
        print(f"swarm: scan ticks answered in time per agent: min {worst:.0%}, mean {mean:.0%}")
        if result.get("mode") == "real_time":
            print(headroom_line(result, worst, mean))
            ages = result["measurements"].get("commit_age_ticks")
            if ages:
                print(age_line(ages))
    latency = result["measurements"].get("planning_latency_ms")
    agent_stats = result["measurements"].get("agents", {}).values()
    if latency:
        # From taking the scan to sending the trajectory; with plan slots the wait for one comes before.
        waits = [a["slot_wait_ms"]["p50"] for a in agent_stats if "slot_wait_ms" in a]
        slots = ""
        if waits:
            slots = f"; before it, the wait for a plan slot: p50 {statistics.median(waits):.2f} ms"
        print(f"swarm: planning latency p50 {latency['p50']:.2f} ms, p99 {latency['p99']:.2f} ms{slots}")
    cpu = [a["plan_cpu_ms"]["mean"] for a in agent_stats if "plan_cpu_ms" in a]
    if cpu:
        # Beside the latency: a plan's own CPU; the difference is the wait for a core.
        stages = stage_cpu_means(agent_stats)
        split = ", ".join(f"{stage} {ms:.2f}" for stage, ms in stages.items())
        print(
            f"swarm: planning CPU per plan, mean over agents {sum(cpu) / len(cpu):.2f} ms"
            + (f" ({split})" if split else "")
        )
    lidar = result["measurements"].get("lidar_round_ms")
    if lidar:
        print(f"swarm: world LiDAR round p50 {lidar['p50']:.2f} ms, p99 {lidar['p99']:.2f} ms")
    recording = result["measurements"].get("recording")
    if recording:
        print(
            f"swarm: recorded {recording['messages']} messages ({recording['bytes'] / 1e6:.1f} MB) in "
            f"{path.parent / recording['file']}"
        )
    print(f"swarm: result {path}")


def stage_cpu_means(agent_stats: Iterable[dict]) -> dict[str, float]:
    """Per plan stage (the agents' stage_cpu_ms: guide, features, pointnet, layers, corridor, qp for
    the learned planner), its CPU per plan averaged over the agents that report it."""
    per_stage: dict[str, list[float]] = {}
    for stats in agent_stats:
        for stage, ms in stats.get("stage_cpu_ms", {}).items():
            per_stage.setdefault(stage, []).append(ms)
    return {stage: sum(values) / len(values) for stage, values in per_stage.items()}


if __name__ == "__main__":
    sys.exit(main())
