"""The Rerun side of the 3D view: the optional extra (rerun-sdk) found or refused with the install line,
and one recording stream with its sinks (a spawned native viewer, an .rrd file, a viewer already running)
and its layout. Nothing here knows the swarm's messages (launch/viewing/swarm_viz.py does)."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

APP_ID = "pcswarm"
INSTALL_HINT = "pip install -e .[viz]"


class VizUnavailable(RuntimeError):
    """rerun-sdk is not installed (the optional extra); the message says how to install it."""


def require_rerun() -> Any:
    """The rerun module, or VizUnavailable naming the extra to install."""
    try:
        import rerun
    except ImportError as err:
        raise VizUnavailable(
            f"the 3D view needs rerun-sdk, the project's optional 'viz' extra: {INSTALL_HINT} ({err})"
        ) from None
    return rerun


def blueprint() -> Any:
    """The layout: the 3D scene beside the event log, the timeline on sim time."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="swarm"),
            rrb.TextLogView(origin="events", name="events"),
            column_shares=[4, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time"),
    )


def open_stream(
    save: str | Path | None = None,
    spawn: bool = False,
    viewer: str | None = None,
    recording_id: str | None = None,
) -> Any:
    """A Rerun recording stream logging to each sink asked for: a spawned viewer, an .rrd file, a
    viewer already running at `viewer` (a rerun+http://.../proxy URL). No sink at all: spawn."""
    rr = require_rerun()
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    # The timelines are the run's own (tick, sim_time); the SDK's wall-clock and call-count ones
    # would only say when this process logged.
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    sinks = []
    if spawn or (save is None and viewer is None):
        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            raise VizUnavailable(
                "no display to open a Rerun viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set):"
                " --save FILE.rrd writes the view to open elsewhere with `rerun FILE.rrd`"
            )
        try:
            # The viewer binary ships in the wheel, beside this interpreter: found even when the
            # venv's bin/ is not on PATH. It listens on its default port; the sink connects to it.
            rr.spawn(connect=False, executable_path=_viewer_executable(), recording=rec)
        except RuntimeError as err:
            first = (str(err).strip().splitlines() or [""])[0]
            raise VizUnavailable(
                f"cannot start the Rerun viewer ({first}); --save FILE.rrd writes the view to open"
                " later with `rerun FILE.rrd`"
            ) from None
        sinks.append(rr.GrpcSink())
    if viewer is not None:
        sinks.append(rr.GrpcSink(viewer))
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    return rec


def _viewer_executable() -> str | None:
    """The `rerun` viewer next to this Python (a venv's bin/), else whichever is on PATH."""
    import shutil

    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.is_file() else shutil.which("rerun")


def close_stream(rec: Any, timeout_s: float = 20.0) -> bool:
    """Flush everything logged into the sinks (the .rrd is complete after this); False, with a line on
    stderr, when a viewer sink could not take it (closed, or never reachable)."""
    try:
        rec.flush(timeout_sec=timeout_s)
        return True
    except RuntimeError as err:
        print(f"viz: not everything reached the viewer: {err}", file=sys.stderr)
        return False
    finally:
        rec.disconnect()
