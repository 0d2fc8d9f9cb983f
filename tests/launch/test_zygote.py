"""launch/zygote.py, the fork server agents are forked from: protocol, exit codes, process groups, no
orphans (also when the launcher dies), and a learned swarm end to end through it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from launch.processes import ZYGOTE, ForkServerError, ProcessGroup, pid_gone
from tests.launch.test_learned_swarm import GRID, untrained_checkpoint  # noqa: F401 (a fixture)
from tests.launch.test_swarm import CROSSING, ROOT, processes_mentioning, run_swarm

UNREACHABLE = "tcp/127.0.0.1:1"  # an agent connecting here waits for its router until stopped


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    path = tmp_path / "crossing.yaml"
    path.write_text(CROSSING)
    return path


@pytest.fixture
def group(tmp_path: Path):
    group = ProcessGroup(tmp_path / "logs")
    group.start_fork_server(planner="direct", grace_s=1.0)
    yield group
    group.stop_all(grace_s=1.0)


def waiting_agent(k: int, scenario: Path) -> list[str]:
    return ["--id", str(k), "--scenario", str(scenario), "--connect", UNREACHABLE]


def gone_within(pids: list[int] | str, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        left = processes_mentioning(pids) if isinstance(pids, str) else [p for p in pids if not pid_gone(p)]
        if not left:
            return True
        time.sleep(0.05)
    return False


def test_forked_child_runs_to_completion_and_reports_its_exit_code(group, scenario):
    bad_id = group.spawn_forked("agent-bad", ["--id", "-1", "--scenario", str(scenario)])
    helped = group.spawn_forked("agent-help", ["--help"])
    crash_argv = ["--id", "0", "--scenario", str(scenario), "--log-level", "NO"]
    crashed = group.spawn_forked("agent-crash", crash_argv)
    for child in (bad_id, helped, crashed):
        assert child.wait(30.0), child.name
        assert not child.alive()
    assert (bad_id.exit_code, helped.exit_code, crashed.exit_code) == (2, 0, 1)
    assert "--id must be >= 0" in bad_id.log_path.read_text()
    assert "usage: python -m agent" in helped.log_path.read_text()
    assert "Traceback" in crashed.log_path.read_text()  # an uncaught exception: traceback, exit 1
    assert group.exit_codes()["agent-bad"] == 2 and group.exit_codes()["zygote"] is None


def test_forked_child_is_its_own_session_and_group(group, scenario):
    child = group.spawn_forked("agent-0", waiting_agent(0, scenario))
    assert child.alive() and child.forked
    assert os.getpgid(child.pid) == child.pid and os.getsid(child.pid) == child.pid
    assert Path(f"/proc/{child.pid}/comm").read_text().strip() == "agent-0"
    fds = {os.readlink(f"/proc/{child.pid}/fd/{fd}") for fd in ("0", "1", "2")}
    assert fds == {os.devnull, str(child.log_path)}


def test_killing_a_forked_childs_group(group, scenario):
    child = group.spawn_forked("agent-0", waiting_agent(0, scenario))
    other = group.spawn_forked("agent-1", waiting_agent(1, scenario))
    group.kill("agent-0")
    assert pid_gone(child.pid) and not child.alive()
    assert child.exit_code == -signal.SIGKILL and child.killed_on_purpose
    assert other.alive(), "only that group"


def test_stop_all_leaves_no_process_behind(tmp_path, scenario):
    group = ProcessGroup(tmp_path / "logs")
    group.start_fork_server(planner="direct", grace_s=1.0)
    group.spawn("sleeper", [sys.executable, "-c", "import time; time.sleep(60)", str(tmp_path)])
    forked = [group.spawn_forked(f"agent-{k}", waiting_agent(k, scenario)) for k in range(3)]
    assert all(c.alive() for c in forked)
    assert len(processes_mentioning(str(tmp_path))) == 5  # zygote, sleeper, 3 forked agents
    group.stop_all(grace_s=1.0)
    assert not processes_mentioning(str(tmp_path))
    codes = group.exit_codes()
    assert all(code is not None for code in codes.values()), codes
    assert codes["zygote"] == 0


def test_zygote_answers_a_bad_request_and_exits_when_stdin_closes(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, str(ZYGOTE), "--planner", "direct", "--log-dir", str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        assert json.loads(proc.stdout.readline())["ready"]
        proc.stdin.write(b'not json\n{"name": "x"}\n')
        proc.stdin.flush()
        first, second = json.loads(proc.stdout.readline()), json.loads(proc.stdout.readline())
        assert "bad request" in first["error"] and second["name"] == "x" and "argv" in second["error"]
        proc.stdin.close()
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_spawn_forked_names_the_log_when_the_zygote_is_gone(tmp_path, scenario):
    group = ProcessGroup(tmp_path / "logs")
    server = group.start_fork_server(planner="direct", grace_s=1.0)
    try:
        server.ready.wait(60)
        os.killpg(server.popen.pid, signal.SIGKILL)
        server.popen.wait()
        with pytest.raises(ForkServerError, match="zygote.log"):
            group.spawn_forked("agent-0", waiting_agent(0, scenario))
    finally:
        group.stop_all(grace_s=1.0)
    assert not processes_mentioning(str(tmp_path))


LAUNCHER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    sys.path.insert(0, {root!r})
    from launch.processes import ProcessGroup
    group = ProcessGroup(Path({logs!r}))
    group.start_fork_server(planner="direct", grace_s={grace})
    child = group.spawn_forked("agent-0", {argv!r})
    print(child.pid, group.fork_server.popen.pid, flush=True)
    time.sleep(120)
    """
)


def start_launcher(tmp_path: Path, scenario: Path, grace: float) -> tuple[subprocess.Popen, int, int]:
    code = LAUNCHER.format(
        root=str(ROOT), logs=str(tmp_path / "logs"), grace=grace, argv=waiting_agent(0, scenario)
    )
    launcher = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    child_pid, zygote_pid = map(int, launcher.stdout.readline().split())
    return launcher, child_pid, zygote_pid


def test_a_forked_child_of_a_dead_launcher_is_reachable_by_killpg(tmp_path, scenario):
    launcher, child_pid, zygote_pid = start_launcher(tmp_path, scenario, grace=30.0)
    try:
        os.killpg(launcher.pid, signal.SIGKILL)  # the launcher alone: its children have their own groups
        launcher.wait()
        time.sleep(0.5)
        assert not pid_gone(child_pid), "the zygote waits its grace period before stopping children"
        os.killpg(child_pid, signal.SIGKILL)
        assert gone_within([child_pid], 5.0)
        assert gone_within([zygote_pid], 5.0), "its last child gone, the zygote (stdin closed) exits"
        assert not processes_mentioning(str(tmp_path))
    finally:
        for pid in (child_pid, zygote_pid):
            if not pid_gone(pid):
                os.killpg(pid, signal.SIGKILL)


def test_zygote_stops_the_children_of_a_dead_launcher(tmp_path, scenario):
    launcher, child_pid, zygote_pid = start_launcher(tmp_path, scenario, grace=0.5)
    try:
        os.killpg(launcher.pid, signal.SIGKILL)
        launcher.wait()
        assert gone_within(str(tmp_path), 10.0), "no orphans: SIGTERM after the grace, then SIGKILL"
    finally:
        for pid in (child_pid, zygote_pid):
            if not pid_gone(pid):
                os.killpg(pid, signal.SIGKILL)


def grid8(path: Path) -> Path:
    rows = [
        f"    - {{start: [0.0, {y:.1f}, {z:.1f}], goal: [30.0, {y:.1f}, {z:.1f}]}}"
        for y in (0.0, 1.5, 3.0, 4.5)
        for z in (2.0, 3.5)
    ]
    path.write_text(GRID.replace("grid-16", "grid-8") + "\n".join(rows) + "\n")
    return path


@pytest.mark.slow
def test_eight_learned_agents_forked_end_to_end(tmp_path, untrained_checkpoint):  # noqa: F811
    scenario = grid8(tmp_path / "grid8.yaml")
    proc, result = run_swarm(
        tmp_path,
        "--sim-time",
        "--planner",
        "learned",
        "--checkpoint",
        str(untrained_checkpoint),
        "--scenario",
        str(scenario),
        "--timeout",
        "1.5",
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert result["n_agents"] == 8
    agents = result["measurements"]["agents"]
    assert sorted(agents) == [str(k) for k in range(8)]
    assert all(stats["plans"] > 0 for stats in agents.values()), agents
    processes = result["processes"]
    assert processes["zygote"]["exit_code"] == 0
    assert all(processes[f"agent-{k}"]["exit_code"] == 0 for k in range(8)), processes
    assert {agents[str(k)]["pid"] for k in range(8)} == {processes[f"agent-{k}"]["pid"] for k in range(8)}
    assert (tmp_path / "runs").glob("*/logs/zygote.log")
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_no_fork_server_starts_agents_as_plain_processes(tmp_path, scenario):
    proc, result = run_swarm(
        tmp_path, "--n", "4", "--sim-time", "--scenario", str(scenario), "--timeout", "2", "--no-fork-server"
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "zygote" not in result["processes"]
    assert all(result["processes"][f"agent-{k}"]["exit_code"] == 0 for k in range(4)), result["processes"]
    assert all(stats["plans"] > 0 for stats in result["measurements"]["agents"].values())
    assert not processes_mentioning(str(tmp_path))
