"""Play a recording (comms/recording.py) back onto a Zenoh network, so that monitors and viewers
attach to it as to a live run (`launch/replay.py` is the command line).

Every message goes out on its recorded key with its recorded bytes, through a publisher with the
congestion control of its kind (blocking for traj/clock/event/result, drop for the rest, as live),
in the recorded order. Presence is replayed too: the player declares a liveliness token on
`swarm/<id>/alive` when the agent appeared and undeclares it when the agent died or was killed.

Pacing: `wall` keeps the recorded gaps between messages (divided by `speed`); `sim` paces by the
world's clock messages instead (a clock tick at sim time t goes out at t / speed after the first,
the messages after it follow at once): a sim-time run, recorded as fast as the machine could go,
then plays at the speed of its simulated mission. `speed=inf` sends as fast as possible.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from comms import keys
from comms.codec import MessageError
from comms.messages import schema
from comms.recording import PRESENCE_KIND, RecordedMessage, check_recording, iter_messages, key_class
from comms.session import ZenohOptions, open_session

log = logging.getLogger(__name__)

PACES = ("wall", "sim")
# After the last message: time for the blocking ones to leave the Zenoh session before it closes.
DRAIN_S = 0.3


@dataclass
class PlayStats:
    published: Counter[str] = field(default_factory=Counter)  # messages per key class
    wall_s: float = 0.0
    ticks: list[int] = field(default_factory=list)  # the clock ticks sent, in order
    complete: bool = True  # False: the stop event ended it early

    def as_dict(self) -> dict[str, Any]:
        return {
            "messages": sum(self.published.values()),
            "by_class": dict(sorted(self.published.items())),
            "wall_s": self.wall_s,
            "ticks": len(self.ticks),
            "complete": self.complete,
        }


class Player:
    """Publishes one recording through its own session (peer or client of `opts.connect`)."""

    def __init__(self, opts: ZenohOptions, path: str | Path, allow_truncated: bool = False) -> None:
        self.path = Path(path)
        self.allow_truncated = allow_truncated
        check_recording(self.path, allow_truncated)  # RecordingError now, before any network
        self.session = open_session(opts, "replay")
        self._publishers: dict[str, Any] = {}
        self._tokens: dict[str, Any] = {}

    def _publisher(self, key: str, kind: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            try:
                reliable = schema(kind).reliable
            except KeyError:  # a key outside the contract: newest-wins, like the unreliable kinds
                reliable = False
            cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
            pub = self.session.declare_publisher(key, congestion_control=cc)
            self._publishers[key] = pub
        return pub

    def wait_for_subscriber(self, timeout_s: float, key: str = keys.WORLD_CLOCK) -> bool:
        """Block until some subscriber matches `key` (a monitor on swarm/** does) or the timeout."""
        pub = self._publisher(key, keys.kind_for_key(key))
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def _presence(self, m: RecordedMessage) -> None:
        try:
            alive = bool(m.decode()["alive"])
        except (ValueError, KeyError, TypeError):
            return
        token = self._tokens.pop(m.key, None)
        if token is not None:
            token.undeclare()
        if alive:
            self._tokens[m.key] = self.session.liveliness().declare_token(m.key)

    def play(self, speed: float = 1.0, pace: str = "wall", stop: threading.Event | None = None) -> PlayStats:
        """Publish the whole recording (until `stop` is set); returns what went out."""
        if not speed > 0:
            raise ValueError(f"speed must be > 0 (inf: as fast as possible), got {speed}")
        if pace not in PACES:
            raise ValueError(f"pace must be one of {PACES}, got {pace!r}")
        stats = PlayStats()
        start = time.monotonic()
        origin: float | None = None  # recorded time (s) of the first paced message
        for m in iter_messages(self.path, allow_truncated=self.allow_truncated):
            if stop is not None and stop.is_set():
                stats.complete = False
                break
            stamp = self._stamp(m, pace)
            if stamp is not None and math.isfinite(speed):
                origin = stamp if origin is None else origin
                delay = start + (stamp - origin) / speed - time.monotonic()
                if delay > 0:
                    if stop is not None:
                        stop.wait(delay)
                    else:
                        time.sleep(delay)
            if m.kind == PRESENCE_KIND:
                self._presence(m)
            else:
                self._publisher(m.key, m.kind).put(m.data)
                if m.key == keys.WORLD_CLOCK:
                    stats.ticks.append(self._tick(m))
            stats.published[key_class(m.key, m.kind)] += 1
        time.sleep(DRAIN_S)
        stats.wall_s = time.monotonic() - start
        return stats

    @staticmethod
    def _stamp(m: RecordedMessage, pace: str) -> float | None:
        """The recorded time (s) this message is paced by, None for one that follows at once."""
        if pace == "wall":
            return m.log_time_ns / 1e9
        if m.key != keys.WORLD_CLOCK:
            return None
        try:
            return float(m.decode()["t"])
        except (MessageError, ValueError):
            return None

    @staticmethod
    def _tick(m: RecordedMessage) -> int:
        try:
            return int(m.decode()["tick"])
        except (MessageError, ValueError):
            return -1

    def close(self) -> None:
        for obj in [*self._tokens.values(), *self._publishers.values()]:
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass
        self._tokens, self._publishers = {}, {}
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Player:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
