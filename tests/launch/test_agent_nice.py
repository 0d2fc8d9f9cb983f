"""--agent-nice N / the agent's --nice N: agents below the world's CPU priority in real time, their
session's scheduling group (Linux autogroup) included; refused outside 0-19 before anything starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from agent.__main__ import autogroup_nice
from agent.__main__ import main as agent_main
from agent.__main__ import parse_args as agent_args
from launch import swarm
from launch.run import config as run_config

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = str(ROOT / "scenarios" / "default.yaml")
PROBE = (
    "import os; from agent.__main__ import autogroup_nice, lower_priority; before = os.nice(0);"
    " lower_priority(3); print(os.nice(0) - before, autogroup_nice())"
)


def test_bad_values_are_refused_before_anything_starts(tmp_path, capsys):
    assert agent_main(["--id", "0", "--scenario", DEFAULT, "--nice", "20"]) == 2
    assert "--nice must be 0-19" in capsys.readouterr().err
    assert agent_args(["--id", "0", "--scenario", DEFAULT]).nice == 0
    out = tmp_path / "runs"
    assert swarm.main(["--out", str(out), "--quiet", "--planner", "direct", "--agent-nice", "-1"]) == 2
    assert "--agent-nice must be 0-19" in capsys.readouterr().err
    assert not out.exists()


def test_lower_priority_leaves_a_shared_session_group_alone():
    """Run inside the test runner's session (as from a user's shell): the process is lowered, the
    session's group, which holds the runner too, is not."""
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    steps, group = proc.stdout.split()
    assert steps == "3"
    if group != "None":  # a kernel with a readable autogroup: the runner's, unchanged
        assert group == str(autogroup_nice())


def test_lower_priority_lowers_the_process_and_its_session_group():
    # A session of its own (as every agent is): the group's nice must not touch the test runner's.
    proc = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, start_new_session=True
    )
    assert proc.returncode == 0, proc.stderr
    steps, group = proc.stdout.split()
    assert steps == "3"
    if group != "None":  # a kernel with autogroup: its nice is the process's rank among sessions
        assert group == "3"


def test_agents_rank_below_the_world_in_real_time_only():
    assert run_config.agent_priority(None, sim_time=False) == run_config.REAL_TIME_AGENT_NICE == 10
    assert run_config.agent_priority(None, sim_time=True) == 0
    assert run_config.agent_priority(4, sim_time=True) == 4  # a given value is kept


@pytest.mark.parametrize(
    ("argv", "agent_flag", "expected"),
    [
        ([], "--nice", "10"),
        (["--agent-nice", "0"], "--nice", None),
        ([], "--plan-slots", "auto"),
        (["--plan-slots", "off"], "--plan-slots", None),
    ],
)
def test_swarm_passes_the_real_time_defaults_to_every_agent(argv, agent_flag, expected):
    config = run_config.config_from_args(swarm.parse_args(["--planner", "direct", *argv]))
    flags = run_config.process_flags(config)
    if expected is None:
        assert agent_flag not in flags
    else:
        assert flags[flags.index(agent_flag) + 1] == expected
        parsed = agent_args(["--id", "0", "--scenario", DEFAULT, *flags])
        assert str(parsed.nice if agent_flag == "--nice" else parsed.plan_slots) == expected


@pytest.mark.parametrize(
    ("content", "expected"),
    [("/autogroup-7 nice 4\n", 4), ("", None), ("garbage", None), ("/a nice x", None)],
)
def test_autogroup_nice_reads_the_group_or_says_none(tmp_path, monkeypatch, content, expected):
    group = tmp_path / "autogroup"
    group.write_text(content)
    monkeypatch.setattr("agent.__main__.AUTOGROUP", group)
    assert autogroup_nice() == expected
    monkeypatch.setattr("agent.__main__.AUTOGROUP", tmp_path / "absent")
    assert autogroup_nice() is None


def test_plan_slots_default_to_the_machine_in_real_time_and_off_in_sim_time():
    assert run_config.plan_slot_setting(None, sim_time=False) == run_config.REAL_TIME_PLAN_SLOTS == "auto"
    assert run_config.plan_slot_setting(None, sim_time=True) == "off"
    assert run_config.plan_slot_setting(" 3 ", sim_time=False) == "3"
    assert run_config.plan_slot_setting("OFF", sim_time=True) == "off"
    for bad in ("0", "-1", "two"):
        with pytest.raises(ValueError, match="--plan-slots takes"):
            run_config.plan_slot_setting(bad, sim_time=False)
    with pytest.raises(ValueError, match="real time only"):
        run_config.plan_slot_setting("2", sim_time=True)
