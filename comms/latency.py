"""The raw-Zenoh end of the one-way latency benchmark (launch/benchmarks/comms.py): a subscriber of our
own on a plain Zenoh session, fed by `python -m comms.probe stamp`. Kept here because only comms/ talks
to Zenoh itself; the Bus and TCP ends, the percentiles and the report live with the benchmark."""

from __future__ import annotations

import threading
import time
from typing import Any

from comms import probe
from comms.session import ZenohOptions, open_session


def latencies_from(arrivals: list[tuple[int, int, int]], warmup: int) -> list[float]:
    """One-way seconds of (seq, sent_ns, received_ns) arrivals, the first `warmup` messages (sent while
    routes were still settling) dropped."""
    return [(r - s) * 1e-9 for seq, s, r in arrivals if seq >= warmup]


def zenoh_one_way(opts: ZenohOptions, count: int, hz: float, size: int, warmup: int) -> list[float]:
    """`count` stamped payloads of `size` bytes at `hz` from a probe process to a raw Zenoh subscriber
    of ours: put-to-callback seconds, both ends on time.monotonic_ns (one clock on Linux)."""
    session = open_session(opts, "bench-latency")
    arrivals: list[tuple[int, int, int]] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        now = time.monotonic_ns()
        seq, sent = probe.STAMP.unpack_from(sample.payload.to_bytes())
        arrivals.append((seq, sent, now))
        if seq == count - 1:
            done.set()

    sub = session.declare_subscriber("bench/stamp", on_sample)
    proc = None
    try:
        proc = probe.spawn("stamp", opts, "--count", str(count), "--hz", str(hz), "--size", str(size))
        done.wait(count / hz + 5.0)
        proc.wait(timeout=5.0)
    finally:
        if proc is not None:
            probe.stop(proc)
        sub.undeclare()
        session.close()
    return latencies_from(arrivals, warmup)
