"""launch/swarm.py --help: flags in groups, every flag described, no machine paths; the defaults
themselves unchanged (the scenario default still resolves to the project's scenarios/default.yaml)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from launch import swarm

ROOT = Path(__file__).resolve().parents[2]
GROUPS = (
    "everyday:",
    "planner (agent/planners/settings.py):",
    "advanced real-time tuning:",
    "process faults",
    "faults (applied at each receiver; comms/faults.py):",
    "several hosts (docs/hosts.md):",
    "processes and security:",
)


def swarm_help() -> str:
    done = subprocess.run(
        [sys.executable, "launch/swarm.py", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_help_groups_the_flags_and_prints_no_machine_path() -> None:
    text = swarm_help()
    for group in GROUPS:
        assert re.search(rf"^{re.escape(group)}", text, re.MULTILINE), group
    assert str(ROOT) not in text
    assert "(default: scenarios/default.yaml)" in text
    assert "{direct,expert,learned}" in text


def test_every_flag_is_described(monkeypatch: pytest.MonkeyPatch) -> None:
    actions: list[argparse.Action] = []

    class Built(Exception):
        pass

    def capture(self: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        actions.extend(self._actions)  # the parser swarm.parse_args built, before it parses
        raise Built

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    with pytest.raises(Built):
        swarm.parse_args([])
    assert len(actions) > 40
    undescribed = [action.option_strings for action in actions if not action.help]
    assert not undescribed, undescribed


def test_the_scenario_default_is_the_projects_default_file() -> None:
    args = swarm.parse_args([])
    assert Path(args.scenario) == ROOT / "scenarios" / "default.yaml"
    assert Path(args.out) == ROOT / "runs"
