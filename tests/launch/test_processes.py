"""launch/processes.py with plain (Popen) children: groups, kill, stop_all, exit codes, no orphans."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from launch.processes import ProcessGroup, pid_gone
from tests.launch.test_swarm import processes_mentioning

STUBBORN = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"
# A child that starts a grandchild in its own group and then waits: stop_all must take both.
PARENT = "import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)', sys.argv[1]]); time.sleep(60)"  # noqa: E501


def python(code: str, tag: Path) -> list[str]:
    return [sys.executable, "-c", code, str(tag)]


def test_exit_code_of_a_finished_child(tmp_path):
    group = ProcessGroup(tmp_path / "logs")
    child = group.spawn("three", python("import sys; print('hi'); sys.exit(3)", tmp_path))
    assert child.wait(30.0) and not child.alive()
    assert child.exit_code == 3 and group.exit_codes() == {"three": 3}
    assert not child.forked and group.pids() == {"three": child.pid}
    assert child.log_path.read_text() == "hi\n"
    group.stop_all(grace_s=0.5)


def test_kill_takes_the_whole_group(tmp_path):
    group = ProcessGroup(tmp_path / "logs")
    child = group.spawn("parent", python(PARENT, tmp_path))
    deadline = time.monotonic() + 30
    while len(processes_mentioning(str(tmp_path))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(processes_mentioning(str(tmp_path))) == 2
    group.kill("parent")
    assert child.exit_code == -signal.SIGKILL and child.killed_on_purpose and pid_gone(child.pid)
    deadline = time.monotonic() + 5
    while processes_mentioning(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not processes_mentioning(str(tmp_path))


def test_stop_all_kills_what_ignores_sigterm_after_the_grace(tmp_path):
    group = ProcessGroup(tmp_path / "logs")
    polite = group.spawn("polite", python("import time; time.sleep(60)", tmp_path))
    stubborn = group.spawn("stubborn", python(STUBBORN, tmp_path))
    time.sleep(0.5)  # let the stubborn one install its handler
    t0 = time.monotonic()
    group.stop_all(grace_s=1.0)
    assert 0.9 < time.monotonic() - t0 < 10
    assert polite.exit_code == -signal.SIGTERM and stubborn.exit_code == -signal.SIGKILL
    assert not processes_mentioning(str(tmp_path))
