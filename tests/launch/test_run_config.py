"""launch/run/config.py config_from_args: swarm.py's flags resolved once into a RunConfig (defaults
filled in by the clock, the faults merged, the remote hosts named), and a flag that cannot fly refused
with its name, before any process starts (no router, no run folder)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from launch import swarm
from launch.run.config import (
    REAL_TIME_AGENT_NICE,
    REAL_TIME_PLAN_SLOTS,
    ConfigError,
    RunConfig,
    config_from_args,
)

ROOT = Path(__file__).resolve().parents[2]
EMPTY_CROSSING = str(ROOT / "scenarios" / "empty-crossing.yaml")
FAULTS_CROSSING = str(ROOT / "scenarios" / "faults-crossing.yaml")


def config(*argv: str) -> RunConfig:
    return config_from_args(swarm.parse_args(["--planner", "direct", *argv]))


def test_sim_time_resolves_the_process_settings_and_the_clock(tmp_path: Path) -> None:
    run = config(
        "--scenario", EMPTY_CROSSING, "--n", "4", "--seed", "5", "--sim-time", "--timeout", "4",
        "--tick-deadline", "0.5", "--out", str(tmp_path), "--no-fork-server", "--quiet", "--no-record",
    )  # fmt: skip
    assert (run.n, run.expanded.seed, run.scenario.name, run.scenario_file) == (
        4,
        5,
        "empty-crossing",
        EMPTY_CROSSING,
    )
    assert (run.sim_time, run.rtf, run.timeout_s, run.tick_deadline_s) == (True, None, 4.0, 0.5)
    assert (run.agent_nice, run.plan_slots, run.layer_routes) == (0, "off", "neighbours")
    assert (run.fork_server, run.quiet, run.record, run.insecure, run.viz) == (
        False,
        True,
        False,
        False,
        None,
    )
    assert run.out == tmp_path and run.planner.planner == "direct" and run.remote == {}
    assert run.network.describe() == "none" and run.faults.kills == []
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.n_agents = 4  # type: ignore[attr-defined]


def test_real_time_defaults_and_remote_hosts() -> None:
    run = config(
        "--scenario", EMPTY_CROSSING, "--rtf", "auto", "--remote-agents", "b=2-3", "--remote-agents", "1"
    )
    assert (run.sim_time, run.rtf) == (False, "auto")
    assert (run.agent_nice, run.plan_slots) == (REAL_TIME_AGENT_NICE, REAL_TIME_PLAN_SLOTS)
    assert run.fork_server  # direct forks from the zygote
    assert dict(run.remote) == {"b": (2, 3), "remote-2": (1,)} and run.remote_ids == {1, 2, 3}


def test_the_scenarios_faults_and_the_flags_are_merged() -> None:
    run = config("--scenario", FAULTS_CROSSING, "--sim-time", "--kill", "5@2", "--delay-ms", "0")
    assert [(k.agent, label, origin) for k, label, origin in run.faults.kills] == [
        (4, "faults.kill", "scenario"),
        (5, "--kill", "flag"),
    ]
    assert [(s.agent, label) for s, label, _ in run.faults.stops] == [(2, "faults.stop")]
    assert run.faults.origins["delay_ms"] == "flag" and run.faults.origins["loss"] == "scenario"
    assert run.network.seed == 7 and len(run.network.partitions) == 1
    assert config("--scenario", FAULTS_CROSSING, "--no-scenario-faults").faults.kills == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--n", "0"], "expected at least 1 agent, got 0"),
        (["--rtf", "3"], "--rtf"),
        (["--sim-time", "--rtf", "0.5"], "--rtf serves real time only"),
        (["--tick-deadline", "0"], "--tick-deadline must be positive seconds"),
        (["--agent-nice", "20"], "--agent-nice must be 0-19"),
        (["--plan-slots", "two"], "--plan-slots takes"),
        (["--sim-time", "--plan-slots", "2"], "--plan-slots serves real time only"),
        (["--kill", "9@1"], "--kill names agent 9: there are only agents 0..3"),
        (["--remote-agents", "7"], "--remote-agents names agent 7"),
        (["--remote-agents", "1", "--remote-timeout", "0"], "--remote-timeout must be positive"),
        (["--loss-burst", "3"], "--loss-burst needs --loss"),
        (["--planner", "expert", "--corridor", "0.3"], "--corridor applies to the learned and direct"),
        (["--scenario", "/nonexistent.yaml"], "nonexistent.yaml"),
    ],
)
def test_a_flag_that_cannot_fly_is_refused_naming_it(argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        config("--scenario", EMPTY_CROSSING, *argv)


def test_swarm_prints_the_refusal_and_exits_2_before_any_process(tmp_path: Path, capsys) -> None:
    out = tmp_path / "runs"
    code = swarm.main(
        ["--scenario", EMPTY_CROSSING, "--out", str(out), "--planner", "direct", "--kill", "9@1"]
    )
    assert code == 2
    assert capsys.readouterr().err == "swarm: --kill names agent 9: there are only agents 0..3\n"
    assert not out.exists()
