"""Fork server for agent processes: `python launch/zygote.py --planner learned`.

Imports once what an agent needs (torch too, for the learned planner), then forks one agent per
request: the agents share the parent's pages copy-on-write (libtorch's relocated data, the heap of
imported modules) instead of each building its own. launch/processes.py (ForkServer) is the other end.

Protocol, one JSON object a line. In on stdin: {"name": ..., "argv": [agent CLI args], "log": path}.
Out on stdout: {"ready": true, "pid": ..., "preload_s": ...} once the imports are done, then
{"name": ..., "pid": ...} per request (or {"name": ..., "error": ...}) and {"exit": pid, "code": c}
per child reaped (c as subprocess.Popen.returncode: -N for a signal N). Each child runs in its own
session and process group (its pid), so the launcher signals it with os.killpg as any other child.
When stdin closes (the launcher stopped, or died) the zygote waits --grace seconds for its children,
SIGTERMs what is left, SIGKILLs it a grace later, and exits: it leaves no orphan behind. SIGTERM to
the zygote does the same, at once.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import select
import signal
import sys
import time
import traceback
from typing import Any

from agent.preload import PRELOAD, preload

_RESET_SIGNALS = (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGPIPE)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="launch/zygote.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--planner", default="learned", choices=sorted(PRELOAD), help="what to preload")
    parser.add_argument("--grace", type=float, default=3.0, help="seconds between stdin's end and SIGTERM")
    parser.add_argument(
        "--log-dir", default=None, help="children's logs where a request names none (NAME.log)"
    )
    return parser.parse_args(argv)


class Zygote:
    def __init__(self, grace_s: float, log_dir: str | None) -> None:
        self.grace_s = grace_s
        self.log_dir = log_dir
        self.children: dict[int, str] = {}  # pid -> name, until reaped
        self.python_handlers = {sig: signal.getsignal(sig) for sig in _RESET_SIGNALS}
        self.terminated = False
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        os.set_blocking(self.wake_r, False)
        signal.set_wakeup_fd(self.wake_w)  # SIGCHLD / SIGTERM wake select() at once
        signal.signal(signal.SIGCHLD, lambda *_: None)
        signal.signal(signal.SIGTERM, self._on_term)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the launcher; it stops us
        self.out_ok = True

    def _on_term(self, *_: object) -> None:
        self.terminated = True

    # --- replies -----------------------------------------------------------------------------------

    def reply(self, doc: dict[str, Any]) -> None:
        if not self.out_ok:
            return
        try:
            sys.stdout.write(json.dumps(doc) + "\n")
            sys.stdout.flush()
        except (BrokenPipeError, OSError):
            self.out_ok = False  # the launcher is gone; carry on to the cleanup

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                self.children.clear()
                return
            if pid == 0:
                return
            if self.children.pop(pid, None) is not None:
                self.reply({"exit": pid, "code": os.waitstatus_to_exitcode(status)})

    def signal_children(self, sig: int) -> None:
        for pid in list(self.children):
            try:
                os.killpg(pid, sig)  # the child's group id is its pid (os.setsid)
            except ProcessLookupError:
                pass

    # --- forking -----------------------------------------------------------------------------------

    def fork(self, request: dict[str, Any]) -> None:
        name = str(request.get("name", "?"))
        try:
            argv = [str(a) for a in request["argv"]]
            log = request.get("log") or os.path.join(self.log_dir or ".", f"{name}.log")
        except (KeyError, TypeError) as err:
            self.reply({"name": name, "error": f"bad request: {err!r}"})
            return
        gc.freeze()  # whatever the parent allocated since: into the permanent generation too
        sys.stdout.flush()
        sys.stderr.flush()
        grouped_r, grouped_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(grouped_r)
            self._run_child(name, argv, log, grouped_w)  # never returns
        self.children[pid] = name
        os.close(grouped_w)
        # Reply once the child leads its own group, with its fds in place (it closes its end then, or
        # dies): a killpg of the pid we send is never a no-op, as after Popen() returns.
        while True:
            try:
                os.read(grouped_r, 1)
                break
            except InterruptedError:
                continue
        os.close(grouped_r)
        self.reply({"name": name, "pid": pid})

    def _run_child(self, name: str, argv: list[str], log: str, grouped_w: int) -> None:
        try:
            os.setsid()  # own session and process group, as Popen(start_new_session=True)
            _set_comm(name)
            signal.set_wakeup_fd(-1)
            for sig, handler in self.python_handlers.items():
                signal.signal(sig, handler)  # what a fresh interpreter has
            os.close(self.wake_r)
            os.close(self.wake_w)
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.close(null)
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
            os.close(grouped_w)  # set up as Popen would have it: the zygote may send our pid
            gc.enable()
            import agent.__main__ as agent_main

            sys.argv = [agent_main.__file__, *argv]
        except BaseException:
            traceback.print_exc()
            sys.stderr.flush()
            os._exit(1)
        agent_main.main_then_exit(argv)  # the same exit as a plain `python -m agent`

    # --- the loop ----------------------------------------------------------------------------------

    def serve(self) -> None:
        buf = b""
        stdin_open = True
        eof_at: float | None = None
        termed_at: float | None = None
        while True:
            self.reap()
            if self.terminated and termed_at is None:
                stdin_open, eof_at = False, eof_at or time.monotonic()
                termed_at = time.monotonic()
                self.signal_children(signal.SIGTERM)
            if not stdin_open:
                if not self.children:
                    return
                now = time.monotonic()
                if termed_at is None and now - eof_at >= self.grace_s:
                    termed_at = now
                    self.signal_children(signal.SIGTERM)
                elif termed_at is not None and now - termed_at >= self.grace_s:
                    self.signal_children(signal.SIGKILL)
            fds = [self.wake_r] + ([0] if stdin_open else [])
            try:
                ready, _, _ = select.select(fds, [], [], 0.2)
            except InterruptedError:
                continue
            if self.wake_r in ready:
                try:
                    os.read(self.wake_r, 4096)
                except BlockingIOError:
                    pass
            if stdin_open and 0 in ready:
                chunk = os.read(0, 65536)
                if not chunk:
                    stdin_open, eof_at = False, time.monotonic()
                    continue
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    if line.strip():
                        self.handle(line)

    def handle(self, line: bytes) -> None:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("a request is a JSON object")
        except ValueError as err:
            self.reply({"name": None, "error": f"bad request: {err}"})
            return
        self.fork(request)


def _set_comm(name: str) -> None:
    """Name the child in ps/top (/proc/PID/comm, 15 bytes); its command line stays the zygote's."""
    try:
        pr_set_name = 15
        ctypes.CDLL(None).prctl(pr_set_name, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    zygote = Zygote(args.grace, args.log_dir)  # handlers first: a SIGTERM during the imports counts
    preload_s = preload(args.planner)
    zygote.reply({"ready": True, "pid": os.getpid(), "preload_s": round(preload_s, 3)})
    zygote.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
