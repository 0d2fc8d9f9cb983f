"""Record a run: a subscriber on `swarm/**` (and on the liveliness tokens) writing an MCAP file.

The format is `comms/recording.py`'s (verbatim msgpack wire bytes, one channel per key). The recorder
neither decodes nor validates: it keeps what travelled, invalid messages included, so a replay is the
run as the subscribers saw it. `launch/swarm.py` runs one inside the launcher (unless `--no-record`);
any run can also be recorded from outside:

    python -m comms.recorder --config RUN/monitor.json5 --out run.mcap --until-result

(`--connect tcp/127.0.0.1:<port>` for an --insecure run.)
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import zenoh

from comms import keys
from comms.bus import _drain
from comms.exit import run_then_exit
from comms.recording import RecordingWriter
from comms.session import ZenohOptions, add_zenoh_args, open_session

# Samples buffered between Zenoh and the writing thread. Writing a sample is a few microseconds,
# but a zstd chunk (1 MiB) takes milliseconds: the buffer absorbs that burst rather than
# back-pressuring the publishers.
CHANNEL_CAPACITY = 16384

log = logging.getLogger(__name__)


class Recorder:
    """Records every `swarm/**` message and presence change into `path` until `close()`."""

    def __init__(
        self,
        opts: ZenohOptions,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        key_expr: str = keys.ALL,
    ) -> None:
        self.writer = RecordingWriter(path, metadata)
        self.path = self.writer.path
        self._cond = threading.Condition()
        self.errors = 0  # samples that could not be written (logged once)
        try:
            self._session = open_session(opts, "recorder")
        except BaseException:  # e.g. credentials the router refuses: still a valid (empty) file
            self.writer.close()
            raise
        try:
            sub = self._session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))
            _drain(sub, self._on_sample, "recorder-data")
            live = self._session.liveliness().declare_subscriber(
                key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY), history=True
            )
            _drain(live, self._on_presence, "recorder-presence")
        except BaseException:
            self._session.close()
            self.writer.close()
            raise
        self._subs = [sub, live]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # On the drain thread: an exception would end it, and the recording with it.
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                self.writer.add(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:
            self._count_error()
        with self._cond:
            self._cond.notify_all()

    def _on_presence(self, sample: zenoh.Sample) -> None:
        try:
            self.writer.presence(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        except Exception:
            self._count_error()

    def _count_error(self) -> None:
        self.errors += 1
        if self.errors == 1:  # the first one with its traceback; the count says how many followed
            log.exception("recorder: a sample could not be written to %s", self.path)

    def count(self, key: str) -> int:
        """Messages recorded so far on `key`."""
        return self.writer.counts.get(key, 0)

    def wait_for(self, key: str, timeout_s: float, n: int = 1) -> bool:
        """Block until `n` messages on `key` are recorded (e.g. the world's result) or the timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self.count(key) >= n, timeout_s)

    def counts_by_class(self) -> dict[str, int]:
        return self.writer.counts_by_class()

    def close(self) -> None:
        """Stop listening, then finish the file (its summary and indexes)."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass
        self._subs = []
        if not self._session.is_closed():
            self._session.close()
        self.writer.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m comms.recorder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_zenoh_args(parser)
    parser.add_argument("--out", required=True, help="the MCAP file to write")
    parser.add_argument(
        "--until-result", action="store_true", help="stop once the world's result is recorded"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = parser.parse_args(argv)
    opts = ZenohOptions.from_args(args)
    try:
        opts.require_endpoints()
    except ValueError as err:
        print(f"recorder: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())  # finish the file rather than die mid-chunk
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        rec = Recorder(opts, args.out)
    except ConnectionError as err:
        print(f"recorder: {err}", file=sys.stderr)
        return 1
    with rec:
        print(f"recorder: writing {rec.path}", flush=True)
        while not stop.is_set():
            if args.until_result and rec.wait_for(keys.WORLD_RESULT, 0.2):
                break
            if deadline is not None and time.monotonic() > deadline:
                break
            stop.wait(0.05)
    print(f"recorder: {sum(rec.writer.counts.values())} messages {rec.counts_by_class()} in {rec.path}")
    return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
