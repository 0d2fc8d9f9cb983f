"""A read-only monitor of a running swarm: `python launch/monitor.py --config RUN/monitor.json5`.

The run folder's monitor.json5 (swarm.py prints its path) holds the router's endpoint and the run's
subscribe-only credentials; `--connect ENDPOINT` alone reaches an --insecure run (or a replay).

Subscribes to swarm/** (world poses and events, every agent's trajectories and layer messages)
and prints a refreshing table: per agent its position, speed, last plan's age and status, and the
message rates. It publishes nothing, so any number of monitors can watch one run, and takes no
network-fault flags (faults are launch/swarm.py's, for the run's own processes).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import defaultdict, deque

import numpy as np

from comms import keys
from comms.bus import Bus
from comms.exit import run_then_exit
from comms.session import ZenohOptions
from launch.viewing.attach import add_watcher_args


class SwarmView:
    """Everything the monitor shows, fed from Zenoh callbacks (which only store)."""

    def __init__(self, bus: Bus, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self.lock = threading.Lock()
        self.arrivals: dict[str, deque] = defaultdict(deque)  # message kind -> arrival times
        self.last_traj: dict[int, tuple[float, str, float]] = {}  # agent -> (wall time, status, plan_ms)
        self.events: deque = deque(maxlen=8)
        self.poses = bus.mailbox("poses", keys.WORLD_POSES)
        self.clock = bus.mailbox("clock", keys.WORLD_CLOCK)
        bus.subscribe("traj", keys.ALL_TRAJS, self._on_traj)
        bus.subscribe("layer", keys.ALL_LAYERS, lambda key, msg: self._count("layer"))
        bus.subscribe("scan", keys.ALL_SCANS, lambda key, msg: self._count("scan"))
        bus.subscribe("event", keys.WORLD_EVENTS, self._on_event)

    def _count(self, kind: str) -> None:
        now = time.monotonic()
        with self.lock:
            q = self.arrivals[kind]
            q.append(now)
            while q and q[0] < now - self.window_s:
                q.popleft()

    def _on_traj(self, key: str, msg: dict) -> None:
        self._count("traj")
        with self.lock:
            self.last_traj[keys.parse_agent_id(key)] = (
                time.monotonic(),
                msg["status"],
                float(msg["plan_ms"]),
            )

    def _on_event(self, key: str, msg: dict) -> None:
        with self.lock:
            self.events.append(
                f"t={msg['t']:.2f}s agent {msg['agent']}: {msg['kind']} {msg['partner']}".rstrip()
            )

    def rates(self) -> dict[str, float]:
        now = time.monotonic()
        with self.lock:
            return {
                kind: sum(t >= now - self.window_s for t in q) / self.window_s
                for kind, q in self.arrivals.items()
            }

    def table(self) -> str:
        clock, poses = self.clock.get(keys.WORLD_CLOCK), self.poses.get(keys.WORLD_POSES)
        if poses is None:
            return "no world poses yet (is a swarm running on that endpoint?)"
        now = time.monotonic()
        head = f"tick {clock['tick']}  t={clock['t']:.2f}s  mode {clock['mode']}" if clock else ""
        rows = [
            head,
            f"{'id':>3} {'x':>7} {'y':>7} {'z':>7} {'speed':>6} {'plan age':>9} {'plan':>9} "
            f"{'plan ms':>8} {'status':>9}",
        ]
        with self.lock:
            last = dict(self.last_traj)
        for i, agent in enumerate(poses["ids"]):
            p, v = poses["positions"][i], poses["velocities"][i]
            age, plan_status, plan_ms = "-", "-", "-"
            if int(agent) in last:
                wall, plan_status, ms = last[int(agent)]
                age, plan_ms = f"{now - wall:.2f}s", f"{ms:.2f}"
            rows.append(
                f"{int(agent):3d} {p[0]:7.2f} {p[1]:7.2f} {p[2]:7.2f} {np.linalg.norm(v):6.2f} {age:>9} "
                f"{plan_status:>9} {plan_ms:>8} {poses['statuses'][i]:>9}"
            )
        rates = self.rates()
        rows.append("rates (msg/s): " + "  ".join(f"{k} {v:.0f}" for k, v in sorted(rates.items())))
        with self.lock:
            rows += ["events:"] + [f"  {e}" for e in self.events]
        return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/monitor.py", description=__doc__)
    add_watcher_args(parser)
    parser.add_argument("--period", type=float, default=0.5, help="refresh period, s")
    parser.add_argument(
        "--once",
        type=float,
        default=None,
        metavar="SECONDS",
        help="watch that long, print one table and exit (no screen refresh)",
    )
    args = parser.parse_args(argv)
    opts = ZenohOptions.from_args(args)
    try:
        opts.require_endpoints()
    except ValueError as err:
        print(f"monitor: {err}", file=sys.stderr)
        return 2
    try:
        bus = Bus(opts, name="monitor")
    except ConnectionError as err:
        print(f"monitor: {err}", file=sys.stderr)
        return 1
    with bus:
        view = SwarmView(bus)
        if args.once is not None:
            time.sleep(args.once)
            print(view.table())
            return 0
        try:
            while True:
                print("\x1b[2J\x1b[H" + view.table(), flush=True)
                time.sleep(args.period)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
