"""Real OS processes over a loopback router: message exchange, death detection, isolation of two runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from comms_testutil import settle, wait_until

from comms import keys, probe
from comms.bus import Bus
from comms.session import Router

REPO_ROOT = Path(__file__).resolve().parents[2]


def layer_msg(tick: int) -> dict[str, Any]:
    return {"tick": tick, "position": np.array([1.0, 2.0, 3.0]), "features": np.arange(5, dtype=np.float32)}


def test_two_processes_exchange_messages(router: Router, make_bus: Any, spawn_probe: Any) -> None:
    bus = make_bus("test")
    echoed = bus.mailbox("layer", keys.layers_of(11))
    joined = bus.watch_presence(keys.presence(11))
    spawn_probe("echo", router.options(), "--id", "10")  # re-publishes agent 10's layers as agent 11's
    assert wait_until(lambda: joined.alive() == {keys.presence(11)}, 5.0)
    settle()
    for k in range(1, keys.N_LAYERS + 1):
        bus.publish("layer", keys.layer(10, k), layer_msg(100 + k))
    assert echoed.wait(lambda m: len(m) == keys.N_LAYERS, 5.0), echoed.latest()
    for k in range(1, keys.N_LAYERS + 1):
        msg = echoed.get(keys.layer(11, k))
        assert msg["tick"] == 100 + k and np.array_equal(msg["features"], np.arange(5, dtype=np.float32))


def _leave_time(router: Router, bus: Bus, spawn_probe: Any, agent_id: int, sig: int) -> float:
    left: dict[str, float] = {}
    bus.watch_presence(keys.presence(agent_id), on_leave=lambda k: left.setdefault(k, time.monotonic()))
    proc = spawn_probe("presence", router.options(), "--id", str(agent_id))
    assert wait_until(lambda: keys.presence(agent_id) in bus.alive(), 5.0)
    t0 = time.monotonic()
    os.killpg(proc.pid, sig)
    assert wait_until(lambda: keys.presence(agent_id) in left, 5.0), "token never vanished"
    return left[keys.presence(agent_id)] - t0


def test_sigkilled_peer_vanishes_within_a_second(router: Router, make_bus: Any, spawn_probe: Any) -> None:
    bus = make_bus("observer")
    elapsed = _leave_time(router, bus, spawn_probe, 3, signal.SIGKILL)
    print(f"SIGKILL -> presence gone after {elapsed * 1000:.0f} ms")
    assert elapsed < 1.0


def test_hung_peer_vanishes_after_the_lease(router: Router, make_bus: Any, spawn_probe: Any) -> None:
    # SIGSTOP keeps the sockets open: only the lease (DEFAULT_LEASE_MS = 1000) can notice.
    bus = make_bus("observer")
    elapsed = _leave_time(router, bus, spawn_probe, 4, signal.SIGSTOP)
    print(f"SIGSTOP -> presence gone after {elapsed * 1000:.0f} ms")
    assert 0.3 < elapsed < 2.0


def test_two_routers_on_one_host_never_mix(spawn_probe: Any) -> None:
    with Router() as ra, Router() as rb, Bus(ra.options(), "a") as a, Bus(rb.options(), "b") as b:
        assert ra.endpoint != rb.endpoint
        a_sees: list[str] = []
        a.subscribe(None, keys.ALL, lambda k, m: a_sees.append(k))
        a.watch_presence(keys.ALL_PRESENCE)
        b.watch_presence(keys.ALL_PRESENCE)
        # A real process in run B, and a peer of run A as a control.
        spawn_probe("presence", rb.options(), "--id", "7")
        with Bus(ra.options(), "a2") as a2:
            a2.declare_presence(keys.presence(1))
            assert wait_until(lambda: keys.presence(7) in b.alive() and keys.presence(1) in a.alive(), 5.0)
            settle()
            for t in range(20):
                b.publish("layer", keys.layer(7, 1), layer_msg(t))
                a2.publish("layer", keys.layer(1, 1), layer_msg(t))
            assert wait_until(lambda: len(a_sees) == 20, 3.0)
            time.sleep(0.3)
        assert set(a_sees) == {keys.layer(1, 1)}
        assert keys.presence(7) not in a.alive() and keys.presence(1) not in b.alive()


@pytest.mark.slow
def test_presence_of_many_processes(router: Router, make_bus: Any, spawn_probe: Any) -> None:
    bus = make_bus("observer")
    bus.watch_presence(keys.ALL_PRESENCE)
    procs = [spawn_probe("presence", router.options(), "--id", str(i)) for i in range(16)]
    assert wait_until(lambda: len(bus.alive()) == 16, 10.0)
    for i in (0, 5, 9):
        t0 = time.monotonic()
        probe.stop(procs[i])
        assert wait_until(lambda i=i: keys.presence(i) not in bus.alive(), 1.0), time.monotonic() - t0
    assert len(bus.alive()) == 13


def _run_python(code: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=REPO_ROOT
    )


def test_unclosed_bus_does_not_hang_interpreter_exit() -> None:
    # A raw zenoh session with a callback subscriber left open hangs exit; a Bus must not.
    code = (
        "from comms.session import Router\nfrom comms.bus import Bus\nfrom comms import keys\n"
        "r = Router()\nb = Bus(r.options(), 'x')\n"
        "b.subscribe('layer', keys.ALL_LAYERS, lambda k, m: None)\nb.mailbox('scan', keys.ALL_SCANS)\n"
        "b.watch_presence(keys.ALL_PRESENCE)\nb.declare_presence(keys.presence(0))\nprint('bye')\n"
    )
    done = _run_python(code, timeout=20.0)
    assert done.returncode == 0 and "bye" in done.stdout, done.stderr


def test_network_free_modules_do_not_load_zenoh() -> None:
    code = "import sys, comms, comms.keys, comms.messages, comms.codec, comms.neighbours\n"
    code += "print('zenoh' in sys.modules)"
    assert _run_python(code, timeout=20.0).stdout.strip() == "False"
