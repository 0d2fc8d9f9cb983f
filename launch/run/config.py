"""A run's configuration: everything launch/swarm.py's flags ask for, resolved and validated once
(`config_from_args`) before any process starts, so that the rest of the run reads one typed, frozen
value (`RunConfig`) rather than the command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from agent.node import NodeConfig
from agent.plan_slots import parse_plan_slots
from agent.planners import DroneConfig
from agent.planners.settings import PlannerSettings, settings_from_args
from comms.faults import FaultConfig, FaultPlan, faults_from_args
from comms.session import LOOPBACK_ANY_PORT
from launch.paths import ROOT
from launch.processes import FORKABLE_PLANNERS
from launch.run.faults import RunFaults, resolve_faults
from launch.run.remote import REMOTE_TIMEOUT_S, remote_hosts
from world.pacing import PaceConfig
from world.scenarios import ExpandedScenario, Scenario, ScenarioError, expand, load_scenario

# In real time the agents run 10 steps of CPU priority below the world and the launcher (the router):
# the world stands in for physics and sensors, which no drone's computer slows down, and at equal
# priority, with each agent a scheduling group of its own (Linux autogroup), 16 learned agents left
# the world a 1/18 share in their bursts: its LiDAR round p99 was ~100 ms (12 ms beside cheap agents)
# and 18 % of the ticks were answered in time; at nice 5 33 %, at 10 42 %, at 19 37 % (one run each,
# 2026-12-17, commit 2c5cf23, a 2-core VM;
# docs/decisions.md).
REAL_TIME_AGENT_NICE = 10
# In real time every agent plans only while it holds one of the machine's plan slots, one per core
# (agent/plan_slots.py), so plans run to completion instead of all sharing the cores. 16 learned agents
# on a 2-core AMD EPYC VM (2026-12-17, commit e20eaff), four alternating pairs: the world took
# trajectories 1.8 ticks old on average against 5.3 without slots; 61/64 drones reached and 1 collision
# against 47/64 and 14 (docs/decisions.md).
# In sim time the world waits for every plan: no slots.
REAL_TIME_PLAN_SLOTS = "auto"


class ConfigError(ValueError):
    """A flag, or the scenario file, that the run cannot fly with: the message names it (swarm.py prints
    it and exits 2, before any process starts)."""


@dataclass(frozen=True)
class RunConfig:
    """One run, every default filled in: the scenario (as given, loaded and expanded), the planner's
    settings, the processes' settings, the clock, the faults, the remote hosts and the launcher's own
    options. The flags are launch/swarm.py's (their help says what each does)."""

    scenario_file: str  # --scenario as given: what the world and the agents are told to load
    scenario: Scenario
    expanded: ExpandedScenario  # with --n and --seed applied
    planner: PlannerSettings
    faults: RunFaults
    sim_time: bool = False
    rtf: str | None = None  # --rtf as given (real time only); None: the world's default
    timeout_s: float | None = None  # --timeout; None: the scenario's
    tick_deadline_s: float | None = None  # --tick-deadline; None: the world's
    agent_nice: int = 0  # resolved: agent_priority
    plan_slots: str = "off"  # resolved: plan_slot_setting
    layer_routes: str = "neighbours"
    fork_server: bool = True  # agents fork from launch/zygote.py (use_fork_server)
    remote: Mapping[str, tuple[int, ...]] = field(default_factory=dict)  # host -> agents (remote.py)
    remote_timeout_s: float = REMOTE_TIMEOUT_S
    listen: str = LOOPBACK_ANY_PORT
    out: Path = ROOT / "runs"
    grace_s: float = 3.0
    quiet: bool = False
    viz: str | None = None  # None: no 3D view; "": a native viewer; else an .rrd file
    foxglove: int | None = None  # None: no live Foxglove server; else its port (launch/foxglove_live.py)
    record: bool = True
    insecure: bool = False
    argv: tuple[str, ...] = ()  # the command line, as the recording's metadata keeps it

    @property
    def n(self) -> int:
        return self.expanded.n_agents

    @property
    def network(self) -> FaultConfig:
        """The network faults every receiving process applies."""
        return self.faults.network

    @property
    def remote_ids(self) -> frozenset[int]:
        return frozenset(k for ids in self.remote.values() for k in ids)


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


def use_fork_server(no_fork_server: bool, planner: str) -> bool:
    """Agents fork from launch/zygote.py unless --no-fork-server: they share its imports' pages.
    Measured, 16 agents in sim time on a 2-core box: learned 192 -> 45 MiB PSS per agent (50 with
    the zygote's share) and 23 -> 3 s to tick 0; direct 56 -> 20 MiB and 5 -> 1 s."""
    return not no_fork_server and planner in FORKABLE_PLANNERS


def process_flags(config: RunConfig) -> list[str]:
    """The process flags every agent of the run gets (beside its id, scenario, session, stats file and
    planner settings: launch/processes.py agent_argv), here and in the host files of remote hosts."""
    flags: list[str] = []
    if config.agent_nice:
        flags += ["--nice", str(config.agent_nice)]
    if config.plan_slots != "off":
        flags += ["--plan-slots", config.plan_slots]
    if config.layer_routes != "neighbours":
        flags += ["--layer-routes", config.layer_routes]
    if config.sim_time:
        flags.append("--sim-time")
        deadline = config.tick_deadline_s
        if deadline is not None and deadline < 2 * NodeConfig.neighbour_wait_s:
            # An agent must give up on a lost neighbour message before the world gives up on its
            # trajectory, or one lost layer message costs it the tick (and its drone flies a stale plan).
            flags += ["--neighbour-wait-s", f"{deadline / 2:g}"]
    return flags


def config_from_args(args: argparse.Namespace, say: Callable[[str], object] | None = None) -> RunConfig:
    """The RunConfig of launch/swarm.py's flags (its parse_args), every check made before any process
    starts; ConfigError naming the flag (or the scenario file's key) that does not fit. `say` hears the
    planner settings' notes (agent/planners/settings.py resolve)."""
    try:
        scenario = load_scenario(args.scenario)
        expanded = expand(scenario, n_agents=args.n, seed=args.seed)
    except (ScenarioError, ValueError, OSError) as err:
        raise ConfigError(str(err)) from None
    n = expanded.n_agents
    try:
        # The flags alone first: their own mistakes are named by flag, as without a faults: block.
        faults_from_args(args, default_seed=expanded.seed, default_tick_hz=scenario.sensing.rate_hz)
        # The flags given on the command line (swarm.py parse_args: fault_flags_given) override the file.
        flags = FaultPlan.from_args(args, args.fault_flags_given)
        run_faults = resolve_faults(scenario, expanded, flags, args.no_scenario_faults, args.fault_tick_hz)
        remote = remote_hosts(args.remote_agents, n)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    faults = run_faults.network
    if remote and not args.remote_timeout > 0:
        raise ConfigError(f"--remote-timeout must be positive seconds, got {args.remote_timeout}")
    if args.rtf is not None:
        try:
            PaceConfig.parse(args.rtf)
        except ValueError as err:
            raise ConfigError(str(err)) from None
        if args.sim_time:
            raise ConfigError("--rtf serves real time only: sim time waits for every plan")
    if args.tick_deadline is not None and not args.tick_deadline > 0:
        raise ConfigError(f"--tick-deadline must be positive seconds, got {args.tick_deadline}")
    if args.agent_nice is not None and not 0 <= args.agent_nice <= 19:
        raise ConfigError(f"--agent-nice must be 0-19 (a lower priority), got {args.agent_nice}")
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        raise ConfigError(f"--foxglove takes a port 0-65535 (0: any free one), got {args.foxglove}")
    for flag, ids in (
        *((label, (spec.agent,)) for spec, label, _ in run_faults.kills),
        *((label, (spec.agent,)) for spec, label, _ in run_faults.stops),
        *((label, p.agents) for p, (label, _) in zip(faults.partitions, run_faults.partitions, strict=True)),
    ):
        if max(ids) >= n:
            raise ConfigError(f"{flag} names agent {max(ids)}: there are only agents 0..{n - 1}")
    try:
        plan_slots = plan_slot_setting(args.plan_slots, args.sim_time)
        drone = DroneConfig.from_scenario(scenario)
        planner = settings_from_args(args, drone, args.sim_time, say=say)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return RunConfig(
        scenario_file=args.scenario,
        scenario=scenario,
        expanded=expanded,
        planner=planner,
        faults=run_faults,
        sim_time=bool(args.sim_time),
        rtf=args.rtf,
        timeout_s=args.timeout,
        tick_deadline_s=args.tick_deadline,
        agent_nice=agent_priority(args.agent_nice, args.sim_time),
        plan_slots=plan_slots,
        layer_routes=args.layer_routes,
        fork_server=use_fork_server(args.no_fork_server, planner.planner),
        remote=remote,
        remote_timeout_s=args.remote_timeout,
        listen=args.listen,
        out=Path(args.out),
        grace_s=args.grace,
        quiet=bool(args.quiet),
        viz=args.viz,
        foxglove=args.foxglove,
        record=bool(args.record),
        insecure=bool(args.insecure),
        argv=tuple(sys.argv[1:]),
    )
