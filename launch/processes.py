"""Child processes of a run: each in its own process group, always stopped (SIGTERM, then SIGKILL
after a grace period), so no run leaves an orphan behind.

A child is either a plain process (`spawn`, subprocess.Popen) or forked by the run's fork server
(`spawn_forked`, launch/zygote.py: agents that share their imports' pages). Both kinds look the same
here: a pid that is also the group id, `alive()`, `exit_code`, `wait()`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from agent.plan_slots import PLAN_SLOT_DIR
from agent.planners.settings import PlannerSettings
from agent.preload import PRELOAD
from launch.paths import ROOT

ZYGOTE = Path(__file__).resolve().parent / "zygote.py"
ZYGOTE_NAME = "zygote"
# The planners the fork server knows how to preload: the others start as plain processes.
FORKABLE_PLANNERS = tuple(PRELOAD)


def child_environment() -> dict[str, str]:
    """This process's environment with the project first on PYTHONPATH: what every world, agent and
    fork server the launchers start runs under (`python -m agent` finds the project from anywhere)."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return dict(os.environ, PYTHONPATH=path)


def agent_argv(
    agent_id: int,
    scenario: str | Path,
    session: Sequence[str],
    run_dir: Path,
    planner: PlannerSettings,
    flags: Sequence[str] = (),
) -> list[str]:
    """`python -m agent`'s command line for one agent of a run (launch/swarm.py's and a remote host's,
    launch/host.py): its id and scenario, how it joins the run (`session`: its Zenoh flags, the faults'
    among them), its stats file and the plan slots' folder in `run_dir`, every planner setting written
    out (PlannerSettings.to_argv: the agent resolves no default of its own) and the launcher's process
    `flags`."""
    return [
        "--id",
        str(agent_id),
        "--scenario",
        str(scenario),
        *session,
        "--stats-out",
        str(run_dir / "agents" / f"{agent_id}.json"),
        "--plan-slot-dir",  # the machine's own: slots share its cores
        str(run_dir / PLAN_SLOT_DIR),
        *planner.to_argv(),
        *flags,
    ]


class ForkServerError(RuntimeError):
    pass


class ForkServer:
    """The launcher's end of launch/zygote.py: requests on its stdin, replies and exit reports read
    from its stdout by a thread of ours. The zygote's own stderr goes to `log_path`."""

    def __init__(
        self,
        log_path: Path,
        planner: str = "learned",
        grace_s: float = 3.0,
        env: dict[str, str] | None = None,
    ) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, str(ZYGOTE), "--planner", planner, "--grace", str(grace_s)]
        argv += ["--log-dir", str(log_path.parent)]
        with open(log_path, "wb") as log_file:
            self.popen = subprocess.Popen(
                argv,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log_file,
                start_new_session=True,
                env=env,
            )
        self.log_path = log_path
        self.ready = threading.Event()
        self.preload_s: float | None = None
        self._cond = threading.Condition()
        self._replies: list[dict[str, Any]] = []
        self._exits: dict[int, int] = {}
        self._closed = False  # the zygote's stdout ended: no more replies or reports
        self._request_lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, args=(self.popen.stdout,), daemon=True)
        self._reader.start()

    def _read(self, stream: IO[bytes]) -> None:
        for line in stream:
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                if "exit" in doc:
                    self._exits[int(doc["exit"])] = int(doc["code"])
                elif doc.get("ready"):
                    self.preload_s = doc.get("preload_s")
                    self.ready.set()
                else:
                    self._replies.append(doc)
                self._cond.notify_all()
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def fork(self, name: str, argv: list[str], log: Path, timeout_s: float = 120.0) -> int:
        """Ask for one child running `python -m agent *argv`; returns its pid once it exists."""
        request = json.dumps({"name": name, "argv": [str(a) for a in argv], "log": str(log)})
        with self._request_lock:  # one request in flight: the next reply is its answer
            try:
                self.popen.stdin.write(request.encode() + b"\n")
                self.popen.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                raise ForkServerError(self._dead_message()) from None
            deadline = time.monotonic() + timeout_s  # the first reply also waits for the imports
            with self._cond:
                while not self._replies:
                    if self._closed or time.monotonic() > deadline:
                        raise ForkServerError(self._dead_message())
                    self._cond.wait(timeout=0.5)
                reply = self._replies.pop(0)
        if "pid" not in reply:
            raise ForkServerError(f"fork server refused {name}: {reply.get('error')}")
        return int(reply["pid"])

    def _dead_message(self) -> str:
        code = self.popen.poll()
        state = "did not answer" if code is None else f"exited with {code}"
        return f"the fork server (launch/zygote.py) {state}; see {self.log_path}"

    def exit_code(self, pid: int) -> int | None:
        with self._cond:
            return self._exits.get(pid)

    def wait_exit(self, pid: int, timeout_s: float | None = None) -> bool:
        """Until the zygote reports pid's exit (True) or the timeout. Once the zygote is gone its
        children are reparented and reaped by init: then wait for the pid to vanish."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while pid not in self._exits and not self._closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._cond.wait(timeout=0.5 if remaining is None else min(0.5, remaining))
            if pid in self._exits:
                return True
        while not pid_gone(pid):
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def close(self, grace_s: float) -> None:
        """Close its stdin (it exits once its children are gone), wait up to grace_s, then SIGKILL."""
        try:
            self.popen.stdin.close()
        except OSError:
            pass
        try:
            self.popen.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            signal_group(self.popen.pid, signal.SIGKILL)
            self.popen.wait()
        self._reader.join(timeout=5.0)


@dataclass
class Child:
    name: str
    popen: subprocess.Popen | None  # None for a forked child
    log_path: Path | None = None
    killed_on_purpose: bool = False
    forked_pid: int | None = None
    server: ForkServer | None = None  # the fork server that forked it
    paused: bool = False  # SIGSTOPped by ProcessGroup.pause, not resumed yet

    @property
    def pid(self) -> int:
        return self.popen.pid if self.popen is not None else self.forked_pid

    @property
    def forked(self) -> bool:
        return self.popen is None

    def alive(self) -> bool:
        if self.popen is not None:
            return self.popen.poll() is None
        return self.server.exit_code(self.forked_pid) is None and not pid_gone(self.forked_pid)

    @property
    def exit_code(self) -> int | None:
        """As Popen.returncode: None while running (or unknown), -N after signal N."""
        if self.popen is not None:
            return self.popen.poll()
        return self.server.exit_code(self.forked_pid)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Until it has exited (True) or timeout_s passed (False)."""
        if self.popen is None:
            return self.server.wait_exit(self.forked_pid, timeout_s)
        try:
            self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return False
        return True


@dataclass
class ProcessGroup:
    """Every child the launcher started, by name (the fork server, when started, as "zygote")."""

    log_dir: Path
    children: dict[str, Child] = field(default_factory=dict)
    fork_server: ForkServer | None = None

    def spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        with open(log_path, "wb") as log_file:
            popen = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: a signal to us is not a signal to it
                env=env,
            )
        child = Child(name, popen, log_path)
        self.children[name] = child
        return child

    def start_fork_server(
        self, planner: str = "learned", grace_s: float = 3.0, env: dict[str, str] | None = None
    ) -> ForkServer:
        """Start launch/zygote.py (it imports in the background; spawn_forked waits for it)."""
        if self.fork_server is None:
            log_path = self.log_dir / f"{ZYGOTE_NAME}.log"
            self.fork_server = ForkServer(log_path, planner=planner, grace_s=grace_s, env=env)
            self.children[ZYGOTE_NAME] = Child(ZYGOTE_NAME, self.fork_server.popen, log_path)
        return self.fork_server

    def spawn_forked(self, name: str, argv: list[str], timeout_s: float = 120.0) -> Child:
        """A child forked by the fork server running `python -m agent *argv` (agent CLI args only)."""
        if self.fork_server is None:
            raise ForkServerError("spawn_forked needs start_fork_server() first")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        pid = self.fork_server.fork(name, argv, log_path, timeout_s=timeout_s)
        child = Child(name, None, log_path, forked_pid=pid, server=self.fork_server)
        self.children[name] = child
        return child

    def spawn_agent(self, name: str, agent_argv: list[str], env: dict[str, str] | None = None) -> Child:
        """An agent (`python -m agent *agent_argv`): forked by the fork server when one was started, else
        a fresh interpreter."""
        if self.fork_server is not None:
            return self.spawn_forked(name, agent_argv)
        return self.spawn(name, [sys.executable, "-m", "agent", *agent_argv], env)

    def kill(self, name: str) -> None:
        """SIGKILL one child's whole process group, on purpose (fault injection), and wait for it."""
        child = self.children[name]
        child.killed_on_purpose = True
        signal_group(child.pid, signal.SIGKILL)
        child.wait()

    def pause(self, name: str) -> None:
        """SIGSTOP one child's whole process group (fault injection: a hung process); `resume` undoes it."""
        child = self.children[name]
        child.paused = True
        signal_group(child.pid, signal.SIGSTOP)

    def resume(self, name: str) -> None:
        """SIGCONT a child's group stopped by `pause`."""
        child = self.children[name]
        signal_group(child.pid, signal.SIGCONT)
        child.paused = False

    def stop_all(self, grace_s: float = 3.0) -> None:
        """SIGTERM every live child's group, wait up to grace_s, then SIGKILL what is left; the fork
        server last (it has no children left by then, so it exits as its stdin closes). A paused child
        is resumed first: a stopped process would hold its SIGTERM until the SIGKILL."""
        for child in self.children.values():
            if child.paused:
                self.resume(child.name)
        others = [c for name, c in self.children.items() if name != ZYGOTE_NAME or self.fork_server is None]
        live = [c for c in others if c.alive()]
        for child in live:
            signal_group(child.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in live:
            child.wait(max(0.0, deadline - time.monotonic()))
        for child in others:
            # Also the group of a child that exited: anything it left behind goes too.
            signal_group(child.pid, signal.SIGKILL)
            if not child.wait(10.0):
                print(f"processes: {child.name} (pid {child.pid}) survived SIGKILL", file=sys.stderr)
        if self.fork_server is not None:
            self.fork_server.close(grace_s)
            signal_group(self.fork_server.popen.pid, signal.SIGKILL)

    def pids(self) -> dict[str, int]:
        return {name: child.pid for name, child in self.children.items()}

    def exit_codes(self) -> dict[str, int | None]:
        return {name: child.exit_code for name, child in self.children.items()}


def pid_gone(pid: int) -> bool:
    """No such process, or only its zombie (dead, not yet reaped by its parent)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except (FileNotFoundError, ProcessLookupError):
        return True
    state = stat[stat.rfind(b")") + 2 :][:1]
    return state in (b"Z", b"X")


def signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)  # the group id is the child's pid (start_new_session / os.setsid)
    except ProcessLookupError:
        pass
