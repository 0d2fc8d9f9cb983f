"""The Bus: the one object node adapters (agent/node.py, world/node.py, launch/monitor.py) use to talk.

It publishes validated messages, delivers decoded ones to handlers, mailboxes (newest per key) or queues,
and tracks presence through liveliness tokens. Bad messages and failing handlers are counted and logged
(at most once a second), never raised out of the delivery threads.
"""

from __future__ import annotations

import atexit
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from comms import codec, keys
from comms.codec import MessageError
from comms.faults import FaultGate
from comms.messages import schema
from comms.session import ZenohOptions, open_session

log = logging.getLogger(__name__)

Handler = Callable[[str, dict[str, Any]], None]

# Samples buffered per subscription between Zenoh's network threads and the handler thread. When a
# handler falls this far behind, Zenoh waits (back-pressure) rather than drop: a lost traj would stall a
# sim-time tick. 1024 covers a tick's burst of 16 agents x 5 layers many times over.
CHANNEL_CAPACITY = 1024
# How long Bus.close waits, in all, for its delivery threads to end.
DRAIN_JOIN_S = 2.0


def _drain(zsub: Any, on_sample: Callable[[zenoh.Sample], None], name: str) -> threading.Thread:
    """Run `on_sample` for each sample of `zsub` on a daemon thread of our own (returned).

    Why not pass the callback to Zenoh: its callback threads are non-daemon, so a session left open
    (a crash path, a forgotten close) would hang interpreter exit before any atexit hook could run.
    The thread ends when the subscriber is undeclared (recv raises ZError on the closed channel).
    """

    def loop() -> None:
        handler = zsub.handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return
            on_sample(sample)

    thread = threading.Thread(target=loop, name=name, daemon=True)
    thread.start()
    return thread


@dataclass
class BusStats:
    """Message counters of one Bus. received counts messages decoded and handed on; dropped_invalid
    those that failed to decode or validate (per reason in `invalid_by_reason`)."""

    sent: int = 0
    received: int = 0
    dropped_invalid: int = 0
    invalid_by_reason: Counter[str] = field(default_factory=Counter)
    handler_errors: int = 0  # exceptions raised by user handlers / presence callbacks
    queue_overflow: int = 0  # oldest entries dropped by full Bus queues
    fault_dropped: int = 0  # dropped by the fault layer (comms/faults.py), not counted in received
    fault_delayed: int = 0  # held back by the fault layer before delivery

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "received": self.received,
            "dropped_invalid": self.dropped_invalid,
            "invalid_by_reason": dict(self.invalid_by_reason),
            "handler_errors": self.handler_errors,
            "queue_overflow": self.queue_overflow,
            "fault_dropped": self.fault_dropped,
            "fault_delayed": self.fault_delayed,
        }


class _RateLimitedLog:
    """Logs at most one line per `period` seconds; the lines in between are counted into the next one."""

    def __init__(self, logger: logging.Logger, period: float = 1.0) -> None:
        self._log, self._period = logger, period
        self._lock = threading.Lock()
        self._last = -float("inf")
        self._suppressed = 0

    def warning(self, msg: str, *args: Any, **kwargs: Any) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last < self._period:
                self._suppressed += 1
                return
            self._last, suppressed, self._suppressed = now, self._suppressed, 0
        more = f" (+{suppressed} more since the last report)" if suppressed else ""
        self._log.warning(msg + more, *args, **kwargs)


class Subscription:
    """A live subscription; `close()` undeclares it (the Bus also closes it on `Bus.close()`)."""

    def __init__(self, bus: Bus, sub: Any, gate: FaultGate | None = None) -> None:
        self._bus, self._sub, self._gate = bus, sub, gate

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if self._gate is not None:
            self._gate.close()  # messages still held back by a delay are never delivered
        if sub is not None:
            self._bus._forget(self)
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed: nothing left to undeclare


class Mailbox:
    """The newest decoded message per key. Thread-safe; `wait` sleeps on a Condition (no polling)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: dict[str, dict[str, Any]] = {}
        self._updates = 0
        self.subscription: Subscription | None = None

    def _put(self, key: str, msg: dict[str, Any]) -> None:
        with self._cond:
            self._latest[key] = msg
            self._updates += 1
            self._cond.notify_all()

    def latest(self) -> dict[str, dict[str, Any]]:
        """A snapshot {key: newest message}."""
        with self._cond:
            return dict(self._latest)

    def get(self, key: str, default: dict[str, Any] | None = None) -> dict[str, Any] | None:
        with self._cond:
            return self._latest.get(key, default)

    @property
    def updates(self) -> int:
        """How many messages have arrived so far (to wait for 'anything newer than what I saw')."""
        with self._cond:
            return self._updates

    def wait(self, predicate: Callable[[Mapping[str, dict[str, Any]]], bool], timeout: float | None) -> bool:
        """Block until `predicate(latest)` holds or `timeout` (s) passes; returns whether it holds.

        The predicate runs under the mailbox lock on the live mapping: keep it quick, don't mutate it.
        """
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self._latest), timeout)

    def discard(self, key: str) -> None:
        """Forget a key (e.g. a sender whose presence vanished)."""
        with self._cond:
            self._latest.pop(key, None)

    def close(self) -> None:
        if self.subscription is not None:
            self.subscription.close()


class BusQueue(queue.Queue):
    """A queue.Queue of (key, message) fed by a subscription; when full, the oldest entry is dropped."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1 (a bounded queue), got {maxsize}")
        super().__init__(maxsize)
        self.dropped = 0
        self.subscription: Subscription | None = None

    def _offer(self, item: tuple[str, dict[str, Any]]) -> bool:
        """Put without blocking; returns True if an older entry had to be dropped for it."""
        dropped = False
        while True:
            try:
                self.put_nowait(item)
                return dropped
            except queue.Full:
                try:
                    self.get_nowait()
                    self.dropped += 1
                    dropped = True
                except queue.Empty:
                    pass  # a consumer emptied it meanwhile: retry the put

    def close(self) -> None:
        if self.subscription is not None:
            self.subscription.close()


class PresenceWatch:
    """Keys of the liveliness tokens alive under one key expression."""

    def __init__(self, key_expr: str) -> None:
        self.key_expr = key_expr
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self.subscription: Subscription | None = None

    def _join(self, key: str) -> bool:
        with self._lock:
            new = key not in self._alive
            self._alive.add(key)
            return new

    def _leave(self, key: str) -> bool:
        with self._lock:
            present = key in self._alive
            self._alive.discard(key)
            return present

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def close(self) -> None:
        if self.subscription is not None:
            self.subscription.close()
        with self._lock:
            self._alive.clear()  # a closed watch knows nothing any more


class Bus:
    """A Zenoh session with the swarm's codec, counters and presence on top.

    Handlers run on the Bus's delivery threads (one per subscription, fed by Zenoh): they must return
    quickly and must not block, or that subscription's samples back up into Zenoh; hand heavy work to
    your own thread through `queue()` or a `mailbox()`.
    """

    def __init__(self, opts: ZenohOptions, name: str, *, log_period_s: float = 1.0) -> None:
        self.name = name
        self.opts = opts
        self.stats = BusStats()
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._tokens: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}
        self._watches: list[PresenceWatch] = []
        self._drains: list[threading.Thread] = []  # the delivery threads (_drain), joined by close()
        self._closed = False
        self._invalid_log = _RateLimitedLog(log, log_period_s)
        self._handler_log = _RateLimitedLog(log, log_period_s)
        self.session: zenoh.Session = open_session(opts, name)  # escape hatch for the rare raw need
        # Undeclare cleanly at exit if the owner forgot to close (peers then see the tokens go at once).
        atexit.register(self.close)

    # --- publishing ------------------------------------------------------------------------------------

    def publish(self, kind: str, key: str, payload: Mapping[str, Any]) -> None:
        """Encode (validating: MessageError at once for a bad payload) and put on `key`."""
        data = codec.encode(kind, payload)
        self._publisher(kind, key).put(data)
        with self._lock:
            self.stats.sent += 1

    def publish_raw(self, key: str, data: bytes) -> None:
        """Put bytes as they are: for fault injection (malformed messages), never for normal traffic."""
        self.session.put(key, data)
        with self._lock:
            self.stats.sent += 1

    def _publisher(self, kind: str, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                self._check_open()
                pub = self._publishers.get(key)
                if pub is None:
                    # Newest-wins kinds may be dropped under congestion; must-arrive kinds block instead.
                    cc = zenoh.CongestionControl
                    pub = self.session.declare_publisher(
                        key, congestion_control=cc.BLOCK if schema(kind).reliable else cc.DROP
                    )
                    self._publishers[key] = pub
        return pub

    # --- receiving -------------------------------------------------------------------------------------

    def subscribe(
        self, kind: str | None, key_expr: str, handler: Handler, *, remote_only: bool = False
    ) -> Subscription:
        """Call `handler(key, msg)` for each valid message of `kind` on `key_expr`.

        `kind=None` takes the kind from each key (`keys.kind_for_key`), for monitors on `swarm/**`.
        `remote_only=True` drops this Bus's own puts.
        """
        if kind is not None:
            schema(kind)  # fail now, not in the callback, on a typo
        return self._declare(kind, key_expr, handler, remote_only)

    def mailbox(self, kind: str | None, key_expr: str, *, remote_only: bool = False) -> Mailbox:
        """A Mailbox keeping the newest message per key on `key_expr`."""
        box = Mailbox()
        box.subscription = self.subscribe(kind, key_expr, box._put, remote_only=remote_only)
        return box

    def queue(self, kind: str | None, key_expr: str, maxsize: int, *, remote_only: bool = False) -> BusQueue:
        """A bounded queue.Queue of (key, msg); when full the oldest entry is dropped (counted)."""
        q = BusQueue(maxsize)

        def offer(key: str, msg: dict[str, Any]) -> None:
            if q._offer((key, msg)):
                with self._lock:
                    self.stats.queue_overflow += 1

        q.subscription = self.subscribe(kind, key_expr, offer, remote_only=remote_only)
        return q

    def _declare(self, kind: str | None, key_expr: str, handler: Handler, remote_only: bool) -> Subscription:
        def call(key: str, msg: dict[str, Any]) -> None:
            try:
                handler(key, msg)
            except Exception as e:
                self._count_handler_error(key, e)

        # Faults (comms/faults.py): only a subscription that can carry a faulted class gets a gate; with
        # faults off handlers are called directly on the delivery thread, with no queue and no thread.
        faults = self.opts.faults
        gate = None
        if faults.active and (kind is None or faults.for_kind(kind) is not None):
            gate = FaultGate(faults, self.name, call, name=f"bus-{self.name}-faults-{key_expr}")

        def on_sample(sample: zenoh.Sample) -> None:
            # Runs on a delivery thread: nothing may escape from here, or the thread (and the
            # subscription with it) would die.
            try:
                if sample.kind != zenoh.SampleKind.PUT:
                    return
                key = str(sample.key_expr)
                try:
                    k = kind if kind is not None else keys.kind_for_key(key)
                    msg = codec.decode(k, sample.payload.to_bytes())
                except (MessageError, keys.KeyFormatError) as e:
                    self._count_invalid(key, e)
                    return
                if gate is not None:
                    self._offer(gate, k, key, msg)
                    return
                with self._lock:
                    self.stats.received += 1
                call(key, msg)
            except Exception as e:  # a bug in this wrapper itself: still never raise into Zenoh
                self._count_handler_error("<bus>", e)

        with self._lock:
            self._check_open()
            origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
            zsub = self.session.declare_subscriber(
                key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY), allowed_origin=origin
            )
            self._keep_drain(_drain(zsub, on_sample, f"bus-{self.name}-{key_expr}"))
            sub = Subscription(self, zsub, gate)
            self._subs.append(sub)
        return sub

    def _offer(self, gate: FaultGate, kind: str, key: str, msg: dict[str, Any]) -> None:
        """Hand a decoded message to its subscription's fault gate, counting what it does."""
        dropped, delayed = gate.dropped, gate.delayed
        passed = gate.offer(kind, key, msg)
        with self._lock:
            self.stats.received += passed
            self.stats.fault_dropped += gate.dropped - dropped
            self.stats.fault_delayed += gate.delayed - delayed

    def _count_invalid(self, key: str, e: Exception) -> None:
        reason = e.counter_key if isinstance(e, MessageError) else f"key:{type(e).__name__}"
        with self._lock:
            self.stats.dropped_invalid += 1
            self.stats.invalid_by_reason[reason] += 1
        self._invalid_log.warning("[%s] dropped an invalid message on %s: %s", self.name, key, e)

    def _count_handler_error(self, key: str, e: BaseException) -> None:
        with self._lock:
            self.stats.handler_errors += 1
        # The traceback is what a user needs to fix their handler; rate limiting keeps it affordable.
        self._handler_log.warning(
            "[%s] handler for %s raised %s: %s", self.name, key, type(e).__name__, e, exc_info=e
        )

    # --- presence --------------------------------------------------------------------------------------

    def declare_presence(self, key: str) -> None:
        """Hold a liveliness token on `key` (e.g. `keys.presence(my_id)`) until `close()`/`withdraw`."""
        with self._lock:
            self._check_open()
            if key not in self._tokens:
                self._tokens[key] = self.session.liveliness().declare_token(key)

    def withdraw_presence(self, key: str) -> None:
        """Undeclare a token declared by `declare_presence` (a clean leave, seen at once by watchers)."""
        with self._lock:
            token = self._tokens.pop(key, None)
        if token is not None:
            token.undeclare()

    def watch_presence(
        self,
        key_expr: str,
        on_join: Callable[[str], None] | None = None,
        on_leave: Callable[[str], None] | None = None,
    ) -> PresenceWatch:
        """Track liveliness tokens on `key_expr`; tokens already alive are reported first (history).

        `on_join(key)`/`on_leave(key)` run on a delivery thread, once per change: they must not block.
        """
        watch = PresenceWatch(key_expr)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                key = str(sample.key_expr)
                if sample.kind == zenoh.SampleKind.DELETE:
                    changed, cb = watch._leave(key), on_leave
                else:
                    changed, cb = watch._join(key), on_join
                if changed and cb is not None:
                    cb(key)
            except Exception as e:
                self._count_handler_error(str(sample.key_expr), e)

        with self._lock:
            self._check_open()
            zsub = self.session.liveliness().declare_subscriber(
                key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY), history=True
            )
            self._keep_drain(_drain(zsub, on_sample, f"bus-{self.name}-presence-{key_expr}"))
            watch.subscription = Subscription(self, zsub)
            self._subs.append(watch.subscription)
            self._watches.append(watch)
        return watch

    def alive(self) -> set[str]:
        """Keys of all tokens alive under every `watch_presence` of this Bus."""
        with self._lock:
            watches = list(self._watches)
        out: set[str] = set()
        for w in watches:
            out |= w.alive()
        return out

    # --- lifetime --------------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"Bus {self.name!r} is closed")

    def _forget(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def _keep_drain(self, thread: threading.Thread) -> None:
        # Called under self._lock. Threads of subscriptions undeclared since (layer routes come and
        # go) have ended: forget them.
        self._drains = [t for t in self._drains if t.is_alive()] + [thread]

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs, self._subs = self._subs, []
            tokens, self._tokens = list(self._tokens.values()), {}
            pubs, self._publishers = list(self._publishers.values()), {}
        for obj in [*subs, *tokens, *pubs]:
            try:
                obj.close() if isinstance(obj, Subscription) else obj.undeclare()
            except zenoh.ZError:
                pass
        self.session.close()
        # Wait for the delivery threads to leave Zenoh's recv (their channels are closed now). A daemon
        # thread still inside it when the interpreter finalises is torn down mid-call, and the process
        # aborts ("FATAL: exception not rethrown", about 1 exit in 40 on a loaded machine).
        with self._lock:
            drains, self._drains = self._drains, []
        deadline = time.monotonic() + DRAIN_JOIN_S
        for thread in drains:
            if thread is not threading.current_thread():
                thread.join(max(0.0, deadline - time.monotonic()))
        atexit.unregister(self.close)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
