"""`launch/bench.py lease [--lease-ms MS ...] [--n 18] [--hz 50] [--signal SIGKILL SIGSTOP] ...`: how
long a signalled peer's liveliness token takes to vanish under load, for each lease and signal, and how
many tokens vanished unsignalled (false expiries): the experiment behind docs/architecture.md's lease.
One JSON line per (signal, lease).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import time
from typing import Any

from comms import keys, probe
from comms.bus import Bus
from comms.session import DEFAULT_LEASE_MS, Router


def measure_lease(
    lease_ms: int = DEFAULT_LEASE_MS,
    n: int = 18,
    hz: float = 50.0,
    size: int = 1000,
    kill_signal: int = signal.SIGKILL,
    trials: int = 3,
    soak_s: float = 10.0,
    mode: str = "peer",
) -> dict[str, Any]:
    """How long a signalled peer's token takes to vanish, with `n` loaded peers (each sending `size`
    bytes at `hz` to all others), and how many tokens vanished without being signalled (false expiries)
    during `soak_s` of load plus the trials. SIGKILL closes the peer's sockets; SIGSTOP (a hung process)
    leaves them open, so only the lease can notice it.
    """
    left: dict[str, float] = {}
    joins: dict[str, int] = {}
    procs = []

    def on_join(key: str) -> None:
        joins[key] = joins.get(key, 0) + 1

    with Router(lease_ms=lease_ms) as router:
        opts = router.options(lease_ms=lease_ms, mode=mode)
        with Bus(opts, "lease-observer") as bus:
            bus.watch_presence(keys.ALL_PRESENCE, on_join, lambda k: left.setdefault(k, time.monotonic()))
            try:
                for i in range(n):
                    args = ["--id", str(i), "--hz", str(hz), "--size", str(size)]
                    procs.append(probe.spawn("load", opts, *args))
                deadline = time.monotonic() + 10.0
                while len(bus.alive()) < n and time.monotonic() < deadline:
                    time.sleep(0.05)
                joined = len(bus.alive())
                time.sleep(soak_s)
                detect: list[float | None] = []
                false: set[str] = set()
                for k in range(trials):
                    key = keys.presence(k)
                    if key in left:  # it had already expired on its own: a false expiry, no trial
                        false.add(key)
                        detect.append(None)
                        continue
                    t0 = time.monotonic()
                    os.killpg(procs[k].pid, kill_signal)
                    while key not in left and time.monotonic() - t0 < 15.0:
                        time.sleep(0.001)
                    detect.append(round(left[key] - t0, 3) if key in left else None)
                    time.sleep(0.3)
                victims = {keys.presence(k) for k in range(trials)}
                false |= {k for k in left if k not in victims}
            finally:
                for p in procs:
                    probe.stop(p)
    return {
        "lease_ms": lease_ms,
        "mode": mode,
        "n": n,
        "joined": joined,
        "load": f"{n} peers x {hz:g} Hz x {size} B to all",
        "signal": signal.Signals(kill_signal).name,
        "detect_s": detect,
        "false_expiries": sorted(false),
        # Tokens seen joining more than once: a falsely expired peer that came back.
        "rejoined": sorted(k for k, n_joins in joins.items() if n_joins > 1),
        "soak_s": soak_s,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/bench.py lease",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--lease-ms", type=int, nargs="+", default=[500, 1000, 2000])
    parser.add_argument("--n", type=int, default=18)
    parser.add_argument("--hz", type=float, default=50.0)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--signal", nargs="+", default=["SIGKILL", "SIGSTOP"])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--soak-s", type=float, default=10.0)
    parser.add_argument("--mode", default="peer", choices=["peer", "client"])
    ns = parser.parse_args(argv)
    for sig in ns.signal:
        for lease_ms in ns.lease_ms:
            r = measure_lease(
                lease_ms, ns.n, ns.hz, ns.size, getattr(signal, sig), ns.trials, ns.soak_s, ns.mode
            )
            print(json.dumps(r), flush=True)
    return 0
