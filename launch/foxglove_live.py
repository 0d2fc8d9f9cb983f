"""A live Foxglove view of a swarm run: `python launch/foxglove_live.py --config RUN/monitor.json5
[--port 8765]`, then in the Foxglove app: open connection -> Foxglove WebSocket -> ws://localhost:8765.

Needs the optional extra: `pip install -e .[foxglove]` (foxglove-sdk). One process subscribes to the
run's keys through the project's Bus, with the run's subscribe-only monitor.json5 (or `--connect
ENDPOINT` for an --insecure run or a replay), converts what arrives as `launch/replay.py RUN --foxglove
OUT.mcap` converts a recording (the same channels and schemas, timestamps on the run's sim clock), and
serves it on Foxglove's WebSocket protocol (launch/viewing/foxglove_live.py). `swarm.py --foxglove
[PORT]` starts it with the run, before the world; this attaches it to a run already flying, or to a
replay (`launch/replay.py RUN/run.mcap`, then this with `--connect` on the endpoint it prints).

It serves until Ctrl-C, `--duration` seconds, or `--exit-after-result` seconds after the world's result;
a client that connects late still gets the static obstacles, the flown paths, the drones and the goals.
docs/FOXGLOVE.md lists the channels and the layout file to load (docs/foxglove-layout.json).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from comms.exit import run_then_exit
from comms.session import ZenohOptions
from launch.viewing.attach import add_watcher_args
from launch.viewing.foxglove_live import DEFAULT_HOST, DEFAULT_PORT, lower_priority, serve_live
from launch.viewing.foxglove_mcap import FoxgloveUnavailable
from launch.viewing.geometry import GeometryError, run_geometry


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/foxglove_live.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_watcher_args(parser)
    g = parser.add_argument_group("Foxglove server (foxglove-sdk, the 'foxglove' extra)")
    g.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help="WebSocket port (0: any free one; default %(default)s)"
    )
    g.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help="address to serve on (default %(default)s: this machine only; 0.0.0.0: every interface)",
    )
    g.add_argument("--scenario", metavar="FILE", default=None, help="scenario YAML of the run, for d")
    g.add_argument("--radius", type=float, default=None, metavar="D", help="drone radius d, m")
    g.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="stop after this long")
    g.add_argument(
        "--exit-after-result",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop this long after the world's result (default: keep serving the final picture)",
    )
    g.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="lower this process's CPU priority by N (0-19; swarm.py --foxglove: below its agents)",
    )
    g.add_argument(
        "--parent",
        type=int,
        default=None,
        metavar="PID",
        help="stop when the process PID that started this one is gone (swarm.py --foxglove gives it)",
    )
    args = parser.parse_args(argv)
    if not 0 <= args.nice <= 19:
        parser.error(f"--nice must be 0-19 (a lower priority), got {args.nice}")
    if not 0 <= args.port <= 65535:
        parser.error(f"--port must be 0-65535, got {args.port}")
    if args.radius is not None and not args.radius > 0:
        parser.error(f"--radius must be > 0, got {args.radius}")
    opts = ZenohOptions.from_args(args)
    try:
        opts.require_endpoints()
        radius, _, _ = run_geometry(None, args.scenario, args.radius, None)
    except (ValueError, GeometryError) as err:
        print(f"foxglove: {err}", file=sys.stderr)
        return 2
    lower_priority(args.nice)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())  # stop the server and leave the run cleanly
    try:
        stats = serve_live(
            opts,
            port=args.port,
            host=args.host,
            radius=radius,
            duration_s=args.duration,
            exit_after_result_s=args.exit_after_result,
            stop=stop,
            parent_pid=args.parent,
        )
    except FoxgloveUnavailable as err:
        print(f"foxglove: {err}", file=sys.stderr)
        return 2
    except (ConnectionError, OSError, RuntimeError) as err:
        print(f"foxglove: {err}", file=sys.stderr)
        return 1
    print(f"foxglove: {stats.summary()}", flush=True)
    return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
