"""A tiny stand-in process for tests and benchmarks: `python -m comms.probe <role> [zenoh flags]`.

Roles: `presence` (hold a liveliness token), `echo` (re-publish layer messages), `load` (publish raw
payloads at a rate to everyone, and listen to everyone), `stamp` / `bus-stamp` / `tcp-stamp` (send
monotonic-clock timestamps for the latency benchmark: raw Zenoh, through the Bus, plain TCP), `spoof`
(an intruder: well-formed trajectories for agent `--id` that would freeze it, for the security tests),
`garbage` (`--count` malformed messages, round-robin over agent `--id`'s traj and layer keys and the
world's clock, for the robustness tests).
Each prints "ready" once set up, then runs until killed.
"""

from __future__ import annotations

import argparse
import os
import selectors
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

from comms import keys
from comms.bus import Bus
from comms.session import ZenohOptions, add_zenoh_args, open_session

_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STAMP = struct.Struct("<qq")  # (sequence, time.monotonic_ns at send), then padding


def _ready() -> None:
    print("ready", flush=True)


def _forever() -> None:
    while True:
        time.sleep(3600)


def _paced(hz: float, count: int, send: Callable[[int], object]) -> None:
    period = 1.0 / hz
    nxt = time.monotonic()
    for i in range(count):
        send(i)
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def role_presence(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    bus = Bus(opts, f"probe-{ns.id}")
    bus.declare_presence(keys.presence(ns.id))
    _ready()
    _forever()


def role_echo(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Re-publish every valid layer message of agent `id` as agent `id + 1` of the same layer."""
    bus = Bus(opts, f"echo-{ns.id}")

    def echo(key: str, msg: dict) -> None:
        _, k = keys.parse_layer(key)
        bus.publish("layer", keys.layer(ns.id + 1, k), msg)

    bus.subscribe("layer", keys.layers_of(ns.id), echo)
    bus.declare_presence(keys.presence(ns.id + 1))
    _ready()
    _forever()


def role_load(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Presence plus `hz` raw puts of `size` bytes on load/<id>, subscribed to every load/* key."""
    import zenoh

    session = open_session(opts, f"load-{ns.id}")
    _token = session.liveliness().declare_token(keys.presence(ns.id))  # noqa: F841 (held until exit)
    received = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        received[0] += len(sample.payload.to_bytes())

    _sub = session.declare_subscriber("load/*", on_sample)  # noqa: F841
    pub = session.declare_publisher(f"load/{ns.id}")
    payload = bytes(ns.size)
    _ready()
    if ns.hz <= 0:
        _forever()
    _paced(ns.hz, sys.maxsize, lambda _i: pub.put(payload))


def role_stamp(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Wait until someone subscribes to `key`, then send `count` timestamps at `hz`."""
    session = open_session(opts, "stamp")
    pub = session.declare_publisher(ns.key, express=ns.express == 1)
    deadline = time.monotonic() + 10.0
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise SystemExit("stamp: no subscriber matched within 10 s")
        time.sleep(0.01)
    _ready()
    pad = bytes(max(0, ns.size - STAMP.size))
    _paced(ns.hz, ns.count, lambda i: pub.put(STAMP.pack(i, time.monotonic_ns()) + pad))
    time.sleep(0.5)  # let the last samples drain before the session closes
    session.close()


def role_bus_stamp(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Like stamp, through the Bus: layer messages of agent `id` whose tick is the send time (ns)."""
    import numpy as np

    bus = Bus(opts, "bus-stamp")
    key = keys.layer(ns.id, 1)
    pub = bus.session.declare_publisher(key)  # only to learn when the subscriber is there
    deadline = time.monotonic() + 10.0
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise SystemExit("bus-stamp: no subscriber matched within 10 s")
        time.sleep(0.01)
    _ready()
    position = np.zeros(3)

    def send(i: int) -> None:
        features = np.array([i, 0, 0, 0, 0], dtype=np.float32)
        bus.publish("layer", key, {"tick": time.monotonic_ns(), "position": position, "features": features})

    _paced(ns.hz, ns.count, send)
    time.sleep(0.5)
    bus.close()


def role_tcp_stamp(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """The same over a plain TCP connection to 127.0.0.1:`port` (the latency baseline)."""
    sock = socket.create_connection(("127.0.0.1", ns.port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    _ready()
    pad = bytes(max(0, ns.size - STAMP.size))
    _paced(ns.hz, ns.count, lambda i: sock.sendall(STAMP.pack(i, time.monotonic_ns()) + pad))
    sock.shutdown(socket.SHUT_WR)
    sock.close()


SPOOF_TICK = 10**9  # far ahead of any real tick: a world that took one would ignore the agent's own plans


def role_spoof(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Publish `hz` trajectories a second on swarm/<id>/traj (whatever credentials `opts` carry), each
    holding drone `id` where the world's poses last showed it (the origin before any pose), from the
    newest clock time on, with a tick far ahead of the agent's own; `plan_ms` is `--mark`, so that a
    test can tell this sender's messages from the agent's. Counts what it sent on stderr as it goes."""
    import numpy as np

    bus = Bus(opts, f"spoof-{ns.id}")
    clock = bus.mailbox("clock", keys.WORLD_CLOCK)
    poses = bus.mailbox("poses", keys.WORLD_POSES)
    key = keys.traj(ns.id)
    _ready()
    sent = [0]

    def send(i: int) -> None:
        c, p = clock.get(keys.WORLD_CLOCK), poses.get(keys.WORLD_POSES)
        here = np.zeros(3)
        if p is not None and ns.id in list(p["ids"]):
            here = np.asarray(p["positions"][list(p["ids"]).index(ns.id)], dtype=np.float64)
        msg = {
            "tick": SPOOF_TICK + i,
            "t0": 0.0 if c is None else float(c["t"]),
            "duration": 1.0,
            "control_points": np.tile(here, (10, 1)),
            "status": "ok",
            "plan_ms": float(ns.mark),
        }
        bus.publish("traj", key, msg)
        sent[0] += 1
        if sent[0] % 100 == 0:
            print(f"spoof: sent {sent[0]}", file=sys.stderr, flush=True)

    _paced(ns.hz, ns.count if ns.count > 0 else sys.maxsize, send)
    time.sleep(0.5)
    bus.close()


def garbage_payloads() -> list[bytes]:
    """Malformed messages of every sort a receiver must refuse: not msgpack, truncated msgpack, msgpack
    that is not a map, a map without the schema's fields, a wrong schema version, arrays with a lying
    shape, NaNs where numbers must be finite."""
    import msgpack

    nan_points = {"dtype": "<f4", "shape": [10, 3], "data": struct.pack("<30f", *([float("nan")] * 30))}
    lying = {"dtype": "<f8", "shape": [10, 3], "data": b"\x00" * 16}
    return [
        b"\xc1\xff\x00 not msgpack",
        msgpack.packb({"v": 1, "tick": 3, "control_points": lying})[:-5],
        msgpack.packb([1, 2, 3]),
        msgpack.packb({"hello": "world"}),
        msgpack.packb({"v": 999, "tick": 1}),
        msgpack.packb(
            {"v": 1, "tick": 1, "t0": 0.0, "duration": 1.0, "control_points": lying, "status": "ok"}
        ),  # fmt: skip
        msgpack.packb(
            {
                "v": 1,
                "tick": -1,
                "t0": float("nan"),
                "duration": 1.0,
                "control_points": nan_points,
                "status": "ok",
            }
        ),  # fmt: skip
        b"",
    ]


def role_garbage(opts: ZenohOptions, ns: argparse.Namespace) -> None:
    """Once the world's clock runs (so that the run's processes are listening), put `count` malformed
    messages at `hz`, cycling through garbage_payloads() and the keys; prints how many it sent on stderr
    at the end."""
    bus = Bus(opts, f"garbage-{ns.id}")
    clock = bus.mailbox("clock", keys.WORLD_CLOCK)
    targets = [
        keys.traj(ns.id),
        *(keys.layer(ns.id, k) for k in range(1, keys.N_LAYERS + 1)),
        keys.WORLD_CLOCK,
    ]
    payloads = garbage_payloads()
    _ready()
    deadline = time.monotonic() + 60.0
    while clock.get(keys.WORLD_CLOCK) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    sent = [0]

    def send(i: int) -> None:
        bus.publish_raw(targets[i % len(targets)], payloads[i % len(payloads)])
        sent[0] += 1

    _paced(ns.hz, ns.count, send)
    time.sleep(0.5)
    print(f"garbage: sent {sent[0]}", file=sys.stderr, flush=True)
    bus.close()


ROLES = {
    "presence": role_presence,
    "echo": role_echo,
    "load": role_load,
    "stamp": role_stamp,
    "bus-stamp": role_bus_stamp,
    "tcp-stamp": role_tcp_stamp,
    "spoof": role_spoof,
    "garbage": role_garbage,
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=sorted(ROLES))
    parser.add_argument("--id", type=int, default=0, help="agent id this probe stands for")
    parser.add_argument("--hz", type=float, default=50.0)
    parser.add_argument("--size", type=int, default=1000, help="payload bytes (load, stamp)")
    parser.add_argument("--count", type=int, default=1000, help="messages to send (stamp; spoof: 0 forever)")
    parser.add_argument("--mark", type=float, default=0.0, help="spoof: the plan_ms of its messages")
    parser.add_argument("--key", default="bench/stamp")
    parser.add_argument("--port", type=int, default=0, help="TCP port (tcp-stamp)")
    parser.add_argument("--express", type=int, choices=[0, 1], default=0, help="Zenoh express puts (stamp)")
    add_zenoh_args(parser)
    ns = parser.parse_args(argv)
    ROLES[ns.role](ZenohOptions.from_args(ns), ns)


# --- spawning probes (used by tests and benchmarks) ----------------------------------------------------


def spawn(role: str, opts: ZenohOptions, *args: str, ready_timeout: float = 15.0) -> subprocess.Popen[bytes]:
    """Start `python -m comms.probe role ...` in its own process group and wait for its "ready" line.

    The caller must `stop()` it (in a finally/fixture); on a failed start it is stopped here.
    """
    cmd = [sys.executable, "-m", "comms.probe", role, *args, *opts.to_argv()]
    # stderr to a file, not a pipe: a chatty probe must never block on a full pipe nobody reads.
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, start_new_session=True, cwd=_REPO_ROOT)
    proc.stderr_file = err  # type: ignore[attr-defined]
    try:
        _wait_ready(proc, ready_timeout)
    except BaseException:
        stop(proc)
        raise
    return proc


def _wait_ready(proc: subprocess.Popen[bytes], timeout: float) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                raise TimeoutError(f"probe {proc.args} not ready within {timeout} s")
            line = proc.stdout.readline()
            if line.strip() == b"ready":
                return
            if not line:  # EOF: it died
                rc = proc.wait()
                raise RuntimeError(f"probe {proc.args} exited with {rc} before ready:\n{stderr_of(proc)}")


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
    """Signal the probe's whole process group and reap it (safe to call twice)."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
    err = getattr(proc, "stderr_file", None)
    if err is not None and not err.closed:
        err.close()


def stderr_of(proc: subprocess.Popen[bytes]) -> str:
    """What a spawned probe wrote to stderr so far (for failure messages)."""
    err = getattr(proc, "stderr_file", None)
    if err is None or err.closed:
        return ""
    err.flush()
    err.seek(0)
    return err.read().decode(errors="replace")


if __name__ == "__main__":
    main()
