"""Replay a recorded run: `python launch/replay.py RUN/run.mcap [--speed X]`.

Starts a Zenoh router on loopback (or joins one with --connect), prints its endpoint, waits for a
subscriber (a monitor, a viewer: `python launch/monitor.py --connect ENDPOINT`), then publishes every
recorded message on its key with its recorded bytes, in order, with the recorded timing divided by
--speed. Monitors see it as a live run. Recordings come from `launch/swarm.py` (by default)
(format: comms/recording.py; the player: comms/replay.py).

`--viz [--save out.rrd]` shows the recording in Rerun instead (the optional extra: pip install -e .[viz]):
its messages go straight into the viewer code of launch/viz.py (launch/viewing/), with no router and
no pacing (Rerun's timeline plays the run); `--speed`, `--pace` and the Zenoh flags then do not apply.
To watch a paced replay live, run this without --viz and `python launch/viz.py --connect ENDPOINT`
beside it.

`--foxglove OUT.mcap` converts the recording (RECORDING may also be the run folder) into an MCAP file
with Foxglove's own schemas, on the run's sim clock, and prints what it wrote (the optional extra:
pip install -e .[foxglove]; launch/viewing/foxglove_mcap.py, docs/FOXGLOVE.md). Nothing is published.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from comms.exit import run_then_exit
from comms.recording import RecordingError
from comms.replay import PACES, Player
from comms.session import LOOPBACK_ANY_PORT, Router, ZenohOptions
from launch.viewing.attach import add_watcher_args
from launch.viewing.options import add_viewer_args, make_viz
from launch.viewing.recorded import recorded_run_info, view_recording
from launch.viewing.rerun_stream import VizUnavailable, close_stream


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="launch/replay.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "recording", help="an MCAP recording (RUN/run.mcap; with --foxglove the run folder RUN also)"
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="playback speed factor (inf: as fast as possible; default 1)"
    )
    parser.add_argument(
        "--pace",
        choices=PACES,
        default="wall",
        help="wall: the recorded gaps between messages; sim: the world clock's sim time, so a sim-time run"
        " plays at the speed of its mission (default %(default)s)",
    )
    parser.add_argument(
        "--wait-for-subscriber",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="wait this long for a subscriber on swarm/world/clock before playing (0: start at once;"
        " default %(default)s)",
    )
    parser.add_argument(
        "--allow-truncated",
        action="store_true",
        help="play a recording its recorder did not finish (a crash)",
    )
    parser.add_argument(
        "--viz",
        action="store_true",
        help="show the recording in Rerun (launch/viz.py) instead of publishing it: --spawn and/or --save",
    )
    parser.add_argument(
        "--until",
        type=float,
        default=None,
        metavar="SIM_S",
        help="with --viz: draw the run up to this sim time only (e.g. a moment to look at)",
    )
    parser.add_argument(
        "--foxglove",
        metavar="OUT.mcap",
        default=None,
        help="write the run as an MCAP file Foxglove draws (its schemas, sim-time stamps) instead of"
        " publishing it (the 'foxglove' extra)",
    )
    add_watcher_args(parser)  # without --connect: our own router, listening on the first --listen
    add_viewer_args(parser)
    args = parser.parse_args(argv)
    viewer_flags = [
        f for f, v in (("--save", args.save), ("--spawn", args.spawn), ("--viewer", args.viewer)) if v
    ]
    viewer_flags += [
        f
        for f, v in (
            ("--scenario", args.scenario),
            ("--comm-radius", args.comm_radius),
            ("--radius", args.radius),
            ("--saliency", args.saliency),
            ("--until", args.until),
        )
        if v is not None
    ] + (["--no-scans"] if args.no_scans else [])
    if viewer_flags and not args.viz:
        parser.error(f"{', '.join(viewer_flags)}: only with --viz")
    if args.foxglove and args.viz:
        parser.error("--foxglove and --viz: one at a time")
    return args


def to_foxglove(args: argparse.Namespace) -> int:
    """--foxglove: the recording converted into Foxglove's schemas (launch/viewing/foxglove_mcap.py)."""
    from launch.viewing.foxglove_mcap import FoxgloveUnavailable, convert

    try:
        report = convert(args.recording, args.foxglove, allow_truncated=args.allow_truncated)
    except (RecordingError, FoxgloveUnavailable, ValueError, OSError) as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    print(f"replay: {report.summary()}", flush=True)
    for kind, error in sorted(report.errors.items()):
        print(
            f"replay: {report.undecodable[kind]} {kind} messages did not decode, e.g. {error}",
            file=sys.stderr,
        )
    return 0


def view(args: argparse.Namespace) -> int:
    """--viz: the recording into the 3D viewer (launch/viewing/recorded.py), straight from the file."""
    try:
        rec, viz = make_viz(args, recorded_run_info(args.recording, args.allow_truncated))
    except (RecordingError, VizUnavailable, ValueError, FileNotFoundError) as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())  # finish the .rrd rather than die mid-write
    start = time.monotonic()
    try:
        n = view_recording(
            args.recording, viz, allow_truncated=args.allow_truncated, stop=stop, until_s=args.until
        )
    except RecordingError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    finally:
        close_stream(rec)
    print(
        f"replay: drew {n} messages {dict(sorted(viz.counts.items()))} in {time.monotonic() - start:.1f} s"
        + (f"; wrote {args.save}" if args.save else ""),
        flush=True,
    )
    return 130 if stop.is_set() else 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.foxglove:
        return to_foxglove(args)
    if args.viz:
        return view(args)
    if not args.speed > 0:
        print(f"replay: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    opts = ZenohOptions.from_args(args)
    router = None
    try:
        if not opts.connect:
            router = Router(listen=(args.listen or [LOOPBACK_ANY_PORT])[0], lease_ms=opts.lease_ms)
            opts = ZenohOptions(connect=[router.endpoint], lease_ms=opts.lease_ms, mode=opts.mode)
            print(
                f"replay: router at {router.endpoint}  "
                f"(attach: python launch/monitor.py --connect {router.endpoint})",
                flush=True,
            )
        with Player(opts, args.recording, allow_truncated=args.allow_truncated) as player:
            stop = threading.Event()
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: stop.set())
            if args.wait_for_subscriber > 0:
                print(f"replay: waiting up to {args.wait_for_subscriber:g} s for a subscriber", flush=True)
                if not player.wait_for_subscriber(args.wait_for_subscriber):
                    print("replay: nobody subscribed; playing anyway", flush=True)
            print(f"replay: playing {args.recording} at speed {args.speed:g} ({args.pace} pace)", flush=True)
            stats = player.play(speed=args.speed, pace=args.pace, stop=stop)
        print("replay: " + json.dumps(stats.as_dict()), flush=True)
        return 0 if stats.complete else 130
    except RecordingError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    finally:
        if router is not None:
            router.close()


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
