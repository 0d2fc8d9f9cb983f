"""A 3D view of a swarm run in Rerun: `python launch/viz.py --config RUN/monitor.json5 [--save FILE]`.

Needs the optional extra: `pip install -e .[viz]` (rerun-sdk; nothing else in the project imports it).

Live: one viewer process subscribes to the run's keys through the project's Bus (like launch/monitor.py,
with the run's subscribe-only monitor.json5, or `--connect ENDPOINT` for an --insecure run or a replay)
and logs what arrives into one Rerun recording: a spawned native viewer (`--spawn`, the default when no
other sink is named), an .rrd file (`--save`), or a viewer already running (`--viewer URL`). It stops
when the world publishes its result (the run is over), at Ctrl-C, or after `--duration` seconds. Once
subscribed it holds the liveliness token swarm/viewer/alive, which `swarm.py --viz` waits for before it
starts the world.

Offline: `python launch/replay.py RUN/run.mcap --viz [--save out.rrd]` feeds the recording's messages
straight into the same viewer code (no router: every message, as fast as Rerun takes them; Rerun's own
timeline then plays, pauses and scrubs the run).

Why one subscribing process rather than every agent logging into a shared Rerun recording: it costs the
agents nothing (no rerun-sdk in their processes, no logging on their planning path, nothing more on
the 2-core machine per drone), it works unchanged on a replay (a replay is just another publisher),
and it needs only the subscribe-only credentials a run hands out to monitors, so a viewer cannot
publish into a run.

What it draws (the drones, their paths, scans, plans and goals, the obstacles, the communication graph
within R, the events; timelines `tick` and `sim_time`): launch/viewing/swarm_viz.py. R and d come from
the flags, else `--scenario`, else the defaults (launch/viewing/geometry.py). Saliency: `--saliency
CHECKPOINT` colours the scans by PointBackProp computed here, in the viewer, with that checkpoint's
PointNet (launch/viewing/saliency.py): no process publishes saliency.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from comms.exit import run_then_exit
from comms.session import ZenohOptions
from launch.viewing.attach import add_watcher_args
from launch.viewing.live import view_live
from launch.viewing.options import add_viewer_args, make_viz
from launch.viewing.rerun_stream import VizUnavailable, close_stream


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/viz.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_watcher_args(parser)
    add_viewer_args(parser)
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop after this long (default: at the result)",
    )
    parser.add_argument(
        "--keep-going",
        action="store_true",
        help="do not stop at the world's result (e.g. for several replays)",
    )
    args = parser.parse_args(argv)
    opts = ZenohOptions.from_args(args)
    try:
        opts.require_endpoints()
    except ValueError as err:
        print(f"viz: {err}", file=sys.stderr)
        return 2
    try:
        rec, viz = make_viz(args)
    except (VizUnavailable, ValueError, FileNotFoundError) as err:
        print(f"viz: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())  # finish the .rrd rather than die mid-write
    try:
        stats = view_live(opts, viz, until_result=not args.keep_going, duration_s=args.duration, stop=stop)
    except ConnectionError as err:
        print(f"viz: {err}", file=sys.stderr)
        return 1
    finally:
        close_stream(rec)
    print(
        f"viz: drew {stats.drawn} messages {dict(sorted(viz.counts.items()))}"
        + (f", {stats.dropped} dropped (the viewer fell behind)" if stats.dropped else "")
        + (f"; wrote {args.save}" if args.save else ""),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
