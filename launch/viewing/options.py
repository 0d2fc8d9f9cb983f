"""The 3D view's flags (where the view goes and what it draws), shared by launch/viz.py and
`launch/replay.py --viz`, and the viewer they make (`make_viz`)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from launch.viewing.geometry import run_geometry
from launch.viewing.rerun_stream import open_stream, require_rerun
from launch.viewing.saliency import saliency_from_checkpoint
from launch.viewing.swarm_viz import SwarmViz


def add_viewer_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Where the view goes and what it draws (an argument group)."""
    g = parser.add_argument_group("3D view (rerun-sdk, the 'viz' extra)")
    g.add_argument("--save", metavar="FILE.rrd", default=None, help="write the view into a Rerun .rrd file")
    g.add_argument(
        "--spawn",
        action="store_true",
        help="open a native Rerun viewer (the default when neither --save nor --viewer is given)",
    )
    g.add_argument(
        "--viewer",
        metavar="URL",
        default=None,
        help="log into a Rerun viewer already running, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    g.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario YAML of the run, for R and d (default: a recording's own figures, else the scenario"
        " file it names; live: the defaults)",
    )
    g.add_argument(
        "--comm-radius", type=float, default=None, metavar="R", help="edges of the communication graph, m"
    )
    g.add_argument("--radius", type=float, default=None, metavar="D", help="drone radius d, m")
    g.add_argument("--no-scans", action="store_true", help="leave the LiDAR scans out (a smaller .rrd)")
    g.add_argument(
        "--saliency",
        metavar="CHECKPOINT",
        default=None,
        help="colour scan points by PointBackProp saliency, computed in the viewer with this policy",
    )
    return parser


def make_viz(args: argparse.Namespace, run_info: Mapping[str, Any] | None = None) -> tuple[Any, SwarmViz]:
    """(recording stream, SwarmViz) from add_viewer_args' flags; VizUnavailable without the extra,
    ValueError / FileNotFoundError for a bad flag or checkpoint."""
    for name in ("comm_radius", "radius"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if args.scenario is not None and not Path(args.scenario).is_file():
        raise FileNotFoundError(f"--scenario {args.scenario}: no such file")
    require_rerun()
    radius, comm_radius, source = run_geometry(run_info, args.scenario, args.radius, args.comm_radius)
    saliency = None
    if args.saliency is not None:
        try:
            saliency = saliency_from_checkpoint(args.saliency)
        except ImportError as err:
            raise ValueError(f"--saliency needs torch and the policy code: {err}") from None
        except Exception as err:  # CheckpointError, a non-PointNet encoder: say which file and why
            raise ValueError(f"--saliency {args.saliency}: {err}") from None
    rec = open_stream(args.save, args.spawn, args.viewer)
    viz = SwarmViz(rec, radius=radius, comm_radius=comm_radius, scans=not args.no_scans, saliency=saliency)
    print(
        f"viz: drone radius d = {radius:g} m, communication radius R = {comm_radius:g} m ({source})",
        flush=True,
    )
    return rec, viz
