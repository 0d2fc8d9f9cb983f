"""A recorded run into the 3D view (`launch/replay.py RUN/run.mcap --viz`): the recording's drawable
messages go straight into `SwarmViz`, in file order, with no router and no pacing (Rerun's own timeline
then plays, pauses and scrubs the run)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from comms.codec import MessageError
from comms.recording import iter_messages, read_recording
from launch.viewing.swarm_viz import VIEW_KINDS, SwarmViz


def recorded_run_info(path: str | Path, allow_truncated: bool = False) -> dict[str, Any]:
    """The launcher's run metadata of a recording (scenario file, sensing range, drone radius, ...; {}
    when it has none); RecordingError for a file that is not a recording."""
    return read_recording(path, kinds=frozenset(), allow_truncated=allow_truncated).run_info()


def view_recording(
    path: str | Path,
    viz: SwarmViz,
    allow_truncated: bool = False,
    stop: threading.Event | None = None,
    until_s: float | None = None,
) -> int:
    """Feed a recording's drawable messages into `viz`, in file order (up to sim time `until_s`, if
    given); returns how many were drawn. Messages invalid on the wire are skipped, as a live
    subscriber would drop them."""
    n = 0
    for m in iter_messages(path, kinds=VIEW_KINDS, allow_truncated=allow_truncated):
        if stop is not None and stop.is_set():
            break
        try:
            msg = m.decode()
        except (MessageError, ValueError):
            continue
        t = msg.get("t", msg.get("t0"))
        if until_s is not None and t is not None and float(t) > until_s:
            break
        viz.handle(m.key, msg)
        n += 1
    return n
