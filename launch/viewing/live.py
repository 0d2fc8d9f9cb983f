"""The live 3D view: one viewer process subscribes to the run's drawable keys through the project's Bus
(like launch/monitor.py, with the run's subscribe-only credentials) and draws what arrives.

Once subscribed it holds a liveliness token on `keys.VIEWER_PRESENCE` (`swarm/viewer/alive`; the run's
ACL lets the monitor user hold that one token and no other, comms/security.py). The launcher
(`swarm.py --viz`, launch/run/run.py) waits for it with `wait_for_viewer` before it starts the world, so
the view misses nothing: the token travels on the same link as the subscriptions, after them, so a router
that has the token has the subscriptions too.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from comms import keys
from comms.bus import Bus
from comms.session import ZenohOptions

if TYPE_CHECKING:
    from launch.viewing.swarm_viz import SwarmViz

QUEUE_SIZE = 4096  # messages between the Bus's delivery threads and the logging thread
# What the view subscribes to: (message kind, key expression).
LIVE_SUBSCRIPTIONS = (
    ("poses", keys.WORLD_POSES),
    ("obstacles", keys.WORLD_OBSTACLES),
    ("event", keys.WORLD_EVENTS),
    ("event", keys.LAUNCH_KILLS),
    ("result", keys.WORLD_RESULT),
    ("scan", keys.ALL_SCANS),
    ("traj", keys.ALL_TRAJS),
)


@dataclass
class LiveStats:
    drawn: int = 0
    dropped: int = 0  # messages the logging thread could not keep up with (queue full)
    got_result: bool = False


def view_live(
    opts: ZenohOptions,
    viz: SwarmViz,
    until_result: bool = True,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    quiet: bool = False,
) -> LiveStats:
    """Subscribe to the run's drawable keys through the project's Bus and draw what arrives until the
    world's result (unless `until_result` is False), `duration_s`, or `stop`. Holds the viewer's
    presence token from the moment it has subscribed until it stops."""
    stop = stop or threading.Event()
    stats = LiveStats()
    inbox: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue(QUEUE_SIZE)

    def offer(key: str, msg: dict[str, Any]) -> None:
        # On a Bus delivery thread: never block it (Rerun logging happens on the caller's thread).
        try:
            inbox.put_nowait((key, msg))
        except queue.Full:
            stats.dropped += 1

    deadline = None if duration_s is None else time.monotonic() + duration_s
    warned_at = time.monotonic() + 5.0
    with Bus(opts, name="viz") as bus:
        for kind, key_expr in LIVE_SUBSCRIPTIONS:
            bus.subscribe(kind, key_expr, offer)
        # swarm.py --viz waits for this token before it starts the world, so the view misses nothing.
        bus.declare_presence(keys.VIEWER_PRESENCE)
        print(f"viz: subscribed to the run's keys (presence token {keys.VIEWER_PRESENCE})", flush=True)
        while not stop.is_set():
            if deadline is not None and time.monotonic() > deadline:
                break
            try:
                key, msg = inbox.get(timeout=0.1)
            except queue.Empty:
                if not quiet and stats.drawn == 0 and time.monotonic() > warned_at:
                    print(
                        "viz: nothing received yet (is a swarm or a replay running there?)", file=sys.stderr
                    )
                    warned_at = float("inf")
                continue
            viz.handle(key, msg)
            stats.drawn += 1
            if key == keys.WORLD_RESULT:
                stats.got_result = True
                if until_result:
                    break
        # What already arrived is drawn too; the subscriptions close with the Bus.
        while True:
            try:
                key, msg = inbox.get_nowait()
            except queue.Empty:
                break
            viz.handle(key, msg)
            stats.drawn += 1
    return stats


def wait_for_viewer(bus: Bus, timeout_s: float, running: Callable[[], bool] = lambda: True) -> bool:
    """True once a viewer's presence token (`keys.VIEWER_PRESENCE`) is seen on `bus`; False when
    `timeout_s` passes, or `running()` (e.g. the viewer process is still alive) turns False, first."""
    watch = bus.watch_presence(keys.VIEWER_PRESENCE)
    deadline = time.monotonic() + timeout_s
    while keys.VIEWER_PRESENCE not in watch.alive():
        if not running() or time.monotonic() >= deadline:
            return keys.VIEWER_PRESENCE in watch.alive()
        time.sleep(0.05)
    return True
