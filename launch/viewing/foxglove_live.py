"""The live Foxglove view: one process subscribes to a run's keys like any monitor (the run's
subscribe-only monitor.json5), converts what arrives with the converter that writes recorded runs
(launch/viewing/foxglove_mcap.py `Converter`: the same channels, schemas and sim-clock timestamps), and
serves it on Foxglove's WebSocket protocol with the SDK's server (`foxglove.start_server`). The Foxglove
app connects to it (open connection -> Foxglove WebSocket -> ws://localhost:8765; docs/FOXGLOVE.md).

Once subscribed it holds the liveliness token `keys.FOXGLOVE_PRESENCE` (`swarm/foxglove/alive`; the
run's ACL lets the monitor user hold it, comms/security.py); `swarm.py --foxglove` waits for it before
the world starts, as it does for the Rerun view's (launch/viewing/live.py).

What it costs the swarm: one more subscriber at the router (the router sends it each scan, plan, poses
and obstacles message once); the conversion happens here, in its own process, and only for the channels
a client of the server has subscribed to (`Channels.wants`): with no app connected it keeps the little
state the converter needs (statuses, paths, goals) and builds no message but the few the app needs on
connecting. Those (static obstacles, path history, drone bodies, goals: each sent once, or when it
changes) are kept and sent again whenever a client subscribes to their channel, so an app that connects
mid-run sees the whole scene. The app's clock follows the run's (the server's time capability: the
newest sim time it has seen).
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from comms import keys
from comms.bus import Bus
from comms.recording import key_class
from comms.session import ZenohOptions
from launch.paths import ROOT
from launch.viewing.foxglove_mcap import (
    DEFAULT_RADIUS_M,
    DRONES_TOPIC,
    GOALS_TOPIC,
    PATH_HISTORY_TOPIC,
    PATH_PIECE_TICKS,
    STATIC_OBSTACLES_TOPIC,
    ChannelCount,
    Channels,
    Converter,
    require_foxglove,
)

FRONT_END = ROOT / "launch" / "foxglove_live.py"
DEFAULT_PORT = 8765
SERVER_START_S = 30.0  # how long swarm.py --foxglove waits for the server's token before the world starts
LOG_NAME = "foxglove.log"  # in RUN/logs/
DEFAULT_HOST = "127.0.0.1"  # loopback: the app on this machine (--host 0.0.0.0 for another one)
SERVER_NAME = "pcswarm"
QUEUE_SIZE = 4096  # messages between the Bus's delivery threads and the converting thread
# What the server subscribes to: (message kind, key expression); liveliness tokens are watched too.
LIVE_SUBSCRIPTIONS = (
    ("poses", keys.WORLD_POSES),
    ("obstacles", keys.WORLD_OBSTACLES),
    ("event", keys.WORLD_EVENTS),
    ("event", keys.LAUNCH_KILLS),
    ("stop", keys.LAUNCH_STOPS),
    ("result", keys.WORLD_RESULT),
    ("scan", keys.ALL_SCANS),
    ("traj", keys.ALL_TRAJS),
)
# Channels whose newest message is the current picture, sent again to a client that subscribes late.
LATCHED = (STATIC_OBSTACLES_TOPIC, PATH_HISTORY_TOPIC, DRONES_TOPIC, GOALS_TOPIC)


@dataclass
class LiveStats:
    """What the server received and served. `channels`, `scan_clears` and `plan_clears` are the
    converter's counts, as in a file's ConversionReport."""

    port: int = 0
    channels: dict[str, ChannelCount] = field(default_factory=dict)
    received: Counter[str] = field(default_factory=Counter)  # by key class
    failed: Counter[str] = field(default_factory=Counter)  # messages the converter could not take
    dropped: int = 0  # messages the converting thread could not keep up with (queue full)
    resent: int = 0  # latched messages sent again to clients that subscribed
    scan_clears: int = 0
    plan_clears: int = 0
    got_result: bool = False

    def summary(self) -> str:
        served = sum(c.messages for c in self.channels.values())
        got = ", ".join(f"{k} {n}" for k, n in sorted(self.received.items())) or "nothing"
        text = f"received [{got}]; served {served} messages on {len(self.channels)} channels"
        if self.dropped:
            text += f", {self.dropped} dropped (the server fell behind)"
        if self.failed:
            text += f", not converted {dict(sorted(self.failed.items()))}"
        return text


class LiveChannels(Channels):
    """The server's channels: a message is built only for a channel a client has subscribed to; the
    LATCHED channels' newest messages are kept and sent again when a client subscribes to them."""

    def __init__(self, fg: Any, ctx: Any, stats: LiveStats) -> None:
        super().__init__(fg, ctx, stats)
        self.stats = stats
        self._latest: dict[str, tuple[str, Any, int]] = {}
        self._lock = threading.Lock()
        self._subscribed: set[str] = set()  # topics a client subscribed to since the last resend

    def wants(self, topic: str, channel_type: str) -> bool:
        # The channel is made (advertised to clients) even while nobody listens, so that one can.
        return bool(self.channel(topic, channel_type).has_sinks())

    def log(self, topic: str, channel_type: str, message: Any, t_ns: int) -> None:
        super().log(topic, channel_type, message, t_ns)
        if topic in LATCHED:
            self._latest[topic] = (channel_type, message, t_ns)

    def on_subscribe(self, topic: str) -> None:
        """From the server's thread: a client subscribed to `topic` (sent on the converting thread)."""
        with self._lock:
            self._subscribed.add(topic)

    def resend(self) -> None:
        """Send the kept message of each latched channel a client subscribed to since the last call."""
        with self._lock:
            topics, self._subscribed = self._subscribed, set()
        for topic in sorted(topics):
            kept = self._latest.get(topic)
            if kept is not None:
                channel_type, message, t_ns = kept
                self.channel(topic, channel_type).log(message, log_time=t_ns)
                self.stats.resent += 1


def serve_live(
    opts: ZenohOptions,
    port: int = DEFAULT_PORT,
    host: str = DEFAULT_HOST,
    radius: float | None = None,
    duration_s: float | None = None,
    exit_after_result_s: float | None = None,
    stop: threading.Event | None = None,
    quiet: bool = False,
    parent_pid: int | None = None,
) -> LiveStats:
    """Serve the run that `opts` reaches on ws://host:port until `stop`, `duration_s`, (when given)
    `exit_after_result_s` after the world's result, or the process `parent_pid` (the launcher that
    started it) is gone. Port 0: any free port (the log line says which).
    FoxgloveUnavailable without the extra; OSError/RuntimeError when the port cannot be had."""
    fg = require_foxglove()
    import foxglove.websocket as fws

    stop = stop or threading.Event()
    stats = LiveStats()
    ctx = fg.Context()  # our own: nothing else logs into the server
    channels = LiveChannels(fg, ctx, stats)

    class Listener(fws.ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            channels.on_subscribe(str(channel.topic))

    server = fg.start_server(
        name=SERVER_NAME,
        host=host,
        port=port,
        capabilities=[fws.Capability.Time],
        server_listener=Listener(),
        context=ctx,
    )
    stats.port = int(server.port)
    conv = Converter(fg, channels, stats, radius or DEFAULT_RADIUS_M, PATH_PIECE_TICKS)
    inbox: queue.Queue[tuple[str, str, dict[str, Any]]] = queue.Queue(QUEUE_SIZE)

    def offer(cls: str, key: str, msg: dict[str, Any]) -> None:
        # On a Bus delivery thread: never block it (the conversion happens on the caller's thread).
        try:
            inbox.put_nowait((cls, key, msg))
        except queue.Full:
            stats.dropped += 1

    def subscriber(kind: str) -> Any:
        return lambda key, msg: offer(key_class(key, kind), key, msg)

    deadline = None if duration_s is None else time.monotonic() + duration_s
    warned_at = time.monotonic() + 5.0
    clock_ns = -1
    try:
        with Bus(opts, name="foxglove") as bus:
            for kind, key_expr in LIVE_SUBSCRIPTIONS:
                bus.subscribe(kind, key_expr, subscriber(kind))
            bus.watch_presence(
                keys.ALL_PRESENCE,
                on_join=lambda key: offer("presence", key, {"alive": True}),
                on_leave=lambda key: offer("presence", key, {"alive": False}),
            )
            # swarm.py --foxglove waits for this token before it starts the world.
            bus.declare_presence(keys.FOXGLOVE_PRESENCE)
            print(
                f"foxglove: serving ws://{host}:{stats.port} (subscribed to the run's keys; presence token"
                f" {keys.FOXGLOVE_PRESENCE})",
                flush=True,
            )
            while not stop.is_set():
                now = time.monotonic()
                if deadline is not None and now > deadline:
                    break
                if parent_pid is not None and os.getppid() != parent_pid:
                    print("foxglove: the launcher that started this server is gone: stopping", flush=True)
                    break
                channels.resend()
                try:
                    cls, key, msg = inbox.get(timeout=0.1)
                except queue.Empty:
                    if not quiet and not stats.received and now > warned_at:
                        print(
                            "foxglove: nothing received yet (is a swarm or a replay running there?)",
                            file=sys.stderr,
                        )
                        warned_at = float("inf")
                    continue
                stats.received[cls] += 1
                try:
                    conv.handle(key, cls, msg)
                except Exception as err:  # a message the converter cannot take: counted, said once
                    if not stats.failed[cls]:
                        print(f"foxglove: cannot convert {key}: {type(err).__name__}: {err}", file=sys.stderr)
                    stats.failed[cls] += 1
                if conv.now_ns > clock_ns:
                    clock_ns = conv.now_ns
                    server.broadcast_time(clock_ns)
                if cls == "result":
                    conv.flush_metrics()
                    stats.got_result = True
                    if exit_after_result_s is not None:
                        after = time.monotonic() + exit_after_result_s
                        deadline = after if deadline is None else min(deadline, after)
    finally:
        server.stop()
    return stats


def lower_priority(steps: int) -> None:
    """This process `steps` below the default CPU priority: os.nice, and its session's scheduling group
    (Linux autogroup) when it leads that session, as when swarm.py starts it (as agent/__main__.py
    lowers an agent's)."""
    if steps <= 0:
        return
    os.nice(steps)
    if os.getsid(0) != os.getpid():
        return  # run from a shell: the group is the shell's, not ours to lower
    try:
        Path("/proc/self/autogroup").write_text(str(steps))
    except OSError:  # no autogroup: os.nice is the ranking
        pass


def wait_for_server(bus: Bus, timeout_s: float, running: Callable[[], bool] = lambda: True) -> bool:
    """True once the server's presence token (`keys.FOXGLOVE_PRESENCE`) is seen on `bus`; False when
    `timeout_s` passes, or `running()` (e.g. its process is still alive) turns False, first."""
    watch = bus.watch_presence(keys.FOXGLOVE_PRESENCE)
    deadline = time.monotonic() + timeout_s
    while keys.FOXGLOVE_PRESENCE not in watch.alive():
        if not running() or time.monotonic() >= deadline:
            return keys.FOXGLOVE_PRESENCE in watch.alive()
        time.sleep(0.05)
    return True


def start_server_process(
    port: int,
    monitor_config: Path,
    run_dir: Path,
    scenario: str | Path,
    launcher_opts: ZenohOptions,
    nice: int,
) -> subprocess.Popen:
    """launch/foxglove_live.py on a run (swarm.py --foxglove PORT): the monitor's subscribe-only
    credentials, a session of its own `nice` steps down, its log in RUN/logs/foxglove.log. Waits (on a
    session of `launcher_opts`) until it holds its presence token, for at most SERVER_START_S; if it
    does not, says so and returns anyway (the run goes on without it)."""
    argv = [sys.executable, str(FRONT_END), "--config", str(monitor_config), "--port", str(port)]
    argv += ["--scenario", str(scenario), "--nice", str(nice), "--parent", str(os.getpid())]
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "logs" / LOG_NAME
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    with Bus(launcher_opts, name="launcher-foxglove-wait") as bus:
        ready = wait_for_server(bus, SERVER_START_S, running=lambda: proc.poll() is None)
    if ready:
        served = port
        for _ in range(40):  # port 0: the one it got, from the line it prints once subscribed
            found = re.search(r"serving ws://[^ ]*:(\d+) ", log_path.read_text(errors="replace"))
            if found or port:
                served = int(found.group(1)) if found else port
                break
            time.sleep(0.05)
        print(f"swarm: Foxglove live view: ws://localhost:{served} (log {log_path})")
    else:
        why = (
            f"exited with code {proc.returncode}"
            if proc.poll() is not None
            else f"holds no presence token ({keys.FOXGLOVE_PRESENCE}) after {SERVER_START_S:g} s"
        )
        print(f"swarm: the Foxglove server has not subscribed: it {why}; the run goes on; see {log_path}")
    return proc


def stop_server_process(proc: subprocess.Popen | None, grace_s: float) -> None:
    """Stop the server at the end of the run (SIGTERM: it leaves the run cleanly; SIGKILL after
    `grace_s`); its failure never fails the run."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=max(grace_s, 1.0))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.returncode not in (0, -15):
        print(
            f"swarm: the Foxglove server exited with code {proc.returncode} (see logs/{LOG_NAME})",
            file=sys.stderr,
        )
