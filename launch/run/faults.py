"""A run's faults, each with where it came from: the scenario file's `faults:` block and the flags,
merged by the precedence rule (comms/faults.py merge_fault_plans), and the output that says which."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from comms.faults import (
    FAULT_FILE_KEYS,
    FAULT_LIST_KEYS,
    LOSS_MODEL_KEYS,
    ORIGIN_FLAG,
    ORIGIN_SCENARIO,
    FaultConfig,
    FaultPlan,
    KillRandomSpec,
    KillSpec,
    StopSpec,
    merge_fault_plans,
)

# The precedence of the flags over a scenario's faults: block (comms/faults.py merge_fault_plans); the end
# of --help (raw text: the description's formatter keeps line breaks).
FAULT_PRECEDENCE_HELP = """\
faults from the scenario file and from flags (the file's faults: block, docs/faults.md):
  a flag replaces the file's value of its setting: --delay-ms, --jitter-ms, --fault-keys, --fault-seed,
  --kill-world, --kill-random; any of --loss, --loss-burst, --gilbert-elliott replaces the file's whole
  loss model (loss, loss_burst, gilbert_elliott together); --partition, --kill and --stop add to the
  file's partitions, kill and stop lists. --no-scenario-faults ignores the file's block."""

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


def resolve_faults(
    scenario: Any,
    expanded: Any,
    flag_plan: FaultPlan,
    no_scenario_faults: bool = False,
    tick_hz: float | None = None,
) -> RunFaults:
    """The scenario's faults: block (unless --no-scenario-faults) and the flags' faults (`flag_plan`:
    those given on the command line), merged; the random kills drawn for the run's agents. `tick_hz`:
    --fault-tick-hz, else the scenario's. ValueError naming the flag or the block's key that does not
    fit."""
    block: FaultPlan = scenario.faults or FaultPlan()
    file_plan = FaultPlan() if no_scenario_faults else block
    plan, origins = merge_fault_plans(file_plan, flag_plan)
    # Partitions are timed by message ticks: the world ticks at the scenario's sensing rate.
    tick_hz = tick_hz if tick_hz is not None else scenario.sensing.rate_hz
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
        ignored=block if no_scenario_faults and not block.empty else None,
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
