"""Child processes of a run: each in its own process group, always stopped (SIGTERM, then SIGKILL
after a grace period), so no run leaves an orphan behind."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Child:
    name: str
    popen: subprocess.Popen
    log_path: Path | None = None
    killed_on_purpose: bool = False

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None


@dataclass
class ProcessGroup:
    """Every child the launcher started, by name."""

    log_dir: Path
    children: dict[str, Child] = field(default_factory=dict)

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

    def kill(self, name: str) -> None:
        """SIGKILL one child's whole process group, on purpose (fault injection)."""
        child = self.children[name]
        child.killed_on_purpose = True
        _signal_group(child.popen, signal.SIGKILL)
        child.popen.wait()

    def stop_all(self, grace_s: float = 3.0) -> None:
        """SIGTERM every live child's group, wait up to grace_s, then SIGKILL what is left."""
        live = [c for c in self.children.values() if c.alive()]
        for child in live:
            _signal_group(child.popen, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in live:
            try:
                child.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for child in self.children.values():
            # Also the group of a child that exited: anything it left behind goes too.
            _signal_group(child.popen, signal.SIGKILL)
            if child.popen.poll() is None:
                child.popen.wait()

    def pids(self) -> dict[str, int]:
        return {name: child.pid for name, child in self.children.items()}

    def exit_codes(self) -> dict[str, int | None]:
        return {name: child.popen.poll() for name, child in self.children.items()}


def _signal_group(popen: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(popen.pid, sig)  # the group id is the child's pid (start_new_session)
    except ProcessLookupError:
        pass
