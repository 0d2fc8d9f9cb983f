"""Plan slots: at most `count` agents of one machine plan at once, in real time.

Why: on a machine the agents overload, every scan of a tick arrives at once and the scheduler shares
the cores among all the planning threads, so each plan takes about N times its CPU in wall time and
every drone flies a plan made from an old scan. Run to completion, one plan per core, each takes its
CPU time, and the agent waiting for a slot then plans on the newest scan it holds, not the one it had
when it started waiting. Measured 2026-12-17 (commit e20eaff) with 16 learned agents on a 2-core AMD
EPYC VM, four pairs of real time runs (`launch/bench.py realtime --compare slots`; docs/decisions.md): the
trajectories the world took were 1.8 ticks old on average against 5.3 without slots, and 61/64 drones
reached with 1 collision against 47/64 with 14. It cannot add CPU: the agents still fall behind there.

A slot is an exclusive `flock` on one of `count` files in a directory all agents of the machine share
(the run folder's `plan-slots/`). The kernel drops a lock when its holder dies, SIGKILL included, so a
killed agent never keeps a slot.

Waiting: an agent takes any free slot; when all are taken it queues on the slot of its id modulo
`count`, so the agents split into `count` queues. A release wakes every waiter of its slot and the
first to run takes it; the scheduler runs first the one that used the least CPU lately, which favours
the agents that planned least. An agent that has just planned is running while those waiters are
still waking, though, and if it asked again at once (it is behind: a newer scan is in) it would take
the slot straight back, plan after plan. So it asks no sooner than COURTESY_S after giving one back;
an agent that is not behind waits longer than that for its next scan anyway.

Hung holders: a stopped process (`swarm.py --stop`, or a hung planner) keeps its locks. So the blocking
wait on the home slot runs on a thread of its own while the planning thread looks at the other slots
every RECHECK_S and takes one that frees; the home slot still goes to its queue the moment it is
released. And each holder writes the time it took its slot into the slot's file: an agent that has
waited HUNG_S for a home slot held all that time by one holder (no plan takes that long) plans without
a slot (`bypasses`), so a hung holder of the only slot stalls no one for longer. Both are tested with a
SIGSTOPped holder.
"""

from __future__ import annotations

import fcntl
import os
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

# How long after giving a slot back an agent waits before it asks for one again (module doc).
COURTESY_S = 0.002
# While queued on its own slot, how often an agent looks whether another one is free (module doc).
RECHECK_S = 0.02
# A holder that has kept its slot this long is taken for hung (module doc).
HUNG_S = 2.0
_STAMP = struct.Struct("<d")  # time.monotonic() (the machine's clock, the same in every process)
# The slots' directory in a run folder (each host's own run folder for its agents: they share its cores).
PLAN_SLOT_DIR = "plan-slots"


def slots_for_machine() -> int:
    """The default count: the cores this process may run on."""
    return len(os.sched_getaffinity(0))


def parse_plan_slots(value: str) -> int:
    """--plan-slots: "off" 0, "auto" this machine's cores, else a count >= 1 (ValueError otherwise)."""
    value = value.strip().lower()
    if value == "off":
        return 0
    if value == "auto":
        return slots_for_machine()
    count = int(value) if value.isdigit() else 0
    if count < 1:
        raise ValueError(f"--plan-slots takes a count >= 1, auto or off, got {value!r}")
    return count


class PlanSlots:
    """`count` slot files in `directory` (made if missing); `held()` around each plan."""

    def __init__(self, directory: str | Path, count: int, agent_id: int, hung_s: float = HUNG_S) -> None:
        if int(count) < 1:
            raise ValueError(f"plan slots: the count must be >= 1, got {count}")
        if int(agent_id) < 0:
            raise ValueError(f"plan slots: the agent id must be >= 0, got {agent_id}")
        self.directory = Path(directory)
        self.count = int(count)
        self.directory.mkdir(parents=True, exist_ok=True)
        # Opened once: each open file description holds its own lock, so two agents never share one.
        self._fds = [
            os.open(self.directory / f"slot-{k}", os.O_CREAT | os.O_RDWR, 0o600) for k in range(self.count)
        ]
        self._home = int(agent_id) % self.count  # the slot this agent queues on when all are taken
        self._released = -float("inf")  # time.monotonic() when this agent last gave a slot back
        # The queue on the home slot: the queueing thread's own open file of it (so its lock is apart
        # from the planning thread's), whether the planning thread wants it, and whether it has it.
        self._queue_fd = os.open(self.directory / f"slot-{self._home}", os.O_CREAT | os.O_RDWR, 0o600)
        self._queue = threading.Condition()
        self._wanted = False
        self._granted = False
        self._queuer: threading.Thread | None = None
        self.hung_s = float(hung_s)
        self.bypasses = 0  # plans made without a slot, the home slot's holder taken for hung

    @contextmanager
    def held(self) -> Iterator[float]:
        """Hold a slot for the body: a free one at once if there is one, else the first to come of this
        agent's own (queued for) and any other that frees. Gives the milliseconds it waited."""
        started = time.perf_counter()
        pause = self._released + COURTESY_S - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        fd = self._take_free()
        if fd is None:
            fd = self._wait(time.monotonic())
        if fd is None:
            self.bypasses += 1
        else:
            os.pwrite(fd, _STAMP.pack(time.monotonic()), 0)
        try:
            yield (time.perf_counter() - started) * 1e3
        finally:
            if fd is not None:
                fcntl.flock(fd, fcntl.LOCK_UN)
            self._released = time.monotonic()

    def _wait(self, since: float) -> int | None:
        """A slot's file descriptor once one is this agent's, or None when the home slot's holder has
        kept it since before `since` and for hung_s."""
        with self._queue:
            self._wanted = True
            self._queue.notify_all()
        if self._queuer is None:
            self._queuer = threading.Thread(target=self._queue_on_home, name="plan-slot", daemon=True)
            self._queuer.start()
        while True:
            with self._queue:
                if self._queue.wait_for(lambda: self._granted, timeout=RECHECK_S):
                    self._granted = False
                    return self._queue_fd
            fd = self._take_free()
            if fd is not None or self._home_hung(since):
                with self._queue:
                    self._wanted = False
                    if self._granted:  # the queue came through meanwhile: that slot goes back
                        self._granted = False
                        fcntl.flock(self._queue_fd, fcntl.LOCK_UN)
                return fd

    def _home_hung(self, since: float) -> bool:
        """The home slot's holder took it before `since` and has kept it hung_s (a holder that took it
        since has stamped a later time)."""
        now = time.monotonic()
        if now - since < self.hung_s:
            return False
        data = os.pread(self._queue_fd, _STAMP.size, 0)
        if len(data) < _STAMP.size:
            return False
        (taken,) = _STAMP.unpack(data)
        return taken < since and now - taken >= self.hung_s

    def _queue_on_home(self) -> None:
        """The queueing thread: waits for the home slot whenever the planning thread wants it, and hands
        it over, or gives it back when the planning thread took another one meanwhile."""
        while True:
            with self._queue:
                self._queue.wait_for(lambda: self._wanted)
            fcntl.flock(self._queue_fd, fcntl.LOCK_EX)
            with self._queue:
                if self._wanted:
                    self._wanted, self._granted = False, True
                    self._queue.notify_all()
                    continue
            fcntl.flock(self._queue_fd, fcntl.LOCK_UN)

    def _take_free(self) -> int | None:
        for k in range(self.count):
            fd = self._fds[(self._home + k) % self.count]
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue
            return fd
        return None

    def close(self) -> None:
        """Close the slot files (a lock held by one goes with it); not while a slot is held or waited for."""
        for fd in [*self._fds, self._queue_fd]:
            os.close(fd)
        self._fds = []
