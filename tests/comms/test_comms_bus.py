"""Bus over a real loopback router (in-process sessions): delivery, invalid-message accounting, handler
failures, mailboxes, queues, own-put filtering and presence."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import msgpack
import numpy as np
import pytest
from comms_testutil import settle, wait_until

from comms import codec, keys
from comms.bus import Bus
from comms.messages import SCHEMA_VERSION


def layer_msg(tick: int, g: int = 5) -> dict[str, Any]:
    return {"tick": tick, "position": np.array([1.0, 2.0, 3.0]), "features": np.full(g, tick, np.float32)}


def test_publish_subscribe(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    got: list[tuple[str, dict]] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append((k, m)))
    settle()
    a.publish("layer", keys.layer(3, 2), layer_msg(7))
    assert wait_until(lambda: len(got) == 1, 2.0)
    key, msg = got[0]
    assert key == "swarm/3/layer2" and msg["tick"] == 7 and msg["features"].dtype == np.float32
    assert a.stats.sent == 1 and b.stats.received == 1 and b.stats.dropped_invalid == 0


def test_bad_publisher_finds_out_at_once(make_bus: Any) -> None:
    a = make_bus("a")
    with pytest.raises(codec.MessageError, match="features"):
        a.publish("layer", keys.layer(0, 1), dict(layer_msg(1), features=np.array([np.nan] * 5)))
    assert a.stats.sent == 0


def test_malformed_messages_are_counted_and_never_raise(make_bus: Any, caplog: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    got: list[dict] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append(m))
    settle()
    good = msgpack.unpackb(codec.encode("layer", layer_msg(1)))
    bad = [
        b"\x00\xffnot msgpack at all",
        msgpack.packb([1, 2, 3]),
        msgpack.packb(dict(good, tick="one")),
        msgpack.packb(dict(good, v=SCHEMA_VERSION + 1)),
        msgpack.packb({k: v for k, v in good.items() if k != "position"}),
        msgpack.packb(dict(good, color="red")),
        msgpack.packb(dict(good, features=dict(good["features"], shape=[2, 2]))),
        codec.encode(
            "scan",
            {
                "tick": 1,
                "t": 0.0,
                "points": np.zeros((0, 3)),
                "position": np.zeros(3),
                "velocity": np.zeros(3),
                "acceleration": np.zeros(3),
                "quaternion": np.array([1.0, 0, 0, 0]),
                "goal": np.zeros(3),
            },
        ),
    ]
    nan = msgpack.unpackb(codec.encode("layer", layer_msg(1)))
    nan["features"]["data"] = np.array([np.nan] * 5, np.float32).tobytes()
    bad.append(msgpack.packb(nan))
    with caplog.at_level(logging.WARNING, logger="comms.bus"):
        for blob in bad:
            a.publish_raw(keys.layer(1, 1), blob)
        a.publish("layer", keys.layer(1, 1), layer_msg(42))  # a valid one after them still arrives
        assert wait_until(lambda: len(got) == 1, 2.0)
    assert got[0]["tick"] == 42
    assert b.stats.dropped_invalid == len(bad) and b.stats.received == 1
    reasons = b.stats.invalid_by_reason
    assert reasons["layer.<message>:format"] == 2
    assert reasons["layer.v:version"] == 1 and reasons["layer.tick:type"] == 1
    assert reasons["layer.position:missing"] == 1 and reasons["layer.color:unknown"] == 1
    assert reasons["layer.features:nonfinite"] == 1 and reasons["layer.msg:kind"] == 1
    # Logged at most once per second: the burst gives one line, not nine.
    lines = [r for r in caplog.records if "invalid" in r.getMessage()]
    assert len(lines) == 1


def test_failing_handler_is_counted_and_later_messages_still_delivered(make_bus: Any, caplog: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    got: list[int] = []

    def handler(key: str, msg: dict) -> None:
        if msg["tick"] < 3:
            raise RuntimeError("user bug")
        got.append(msg["tick"])

    b.subscribe("layer", keys.ALL_LAYERS, handler)
    settle()
    with caplog.at_level(logging.WARNING, logger="comms.bus"):
        for t in range(5):
            a.publish("layer", keys.layer(0, 1), layer_msg(t))
        assert wait_until(lambda: got == [3, 4], 2.0)
    assert b.stats.handler_errors == 3 and b.stats.received == 5
    assert any("RuntimeError" in r.getMessage() for r in caplog.records)


def test_auto_kind_for_monitors(make_bus: Any) -> None:
    a, mon = make_bus("a"), make_bus("monitor")
    got: dict[str, dict] = {}
    mon.subscribe(None, keys.ALL, lambda k, m: got.__setitem__(k, m))
    settle()
    a.publish("layer", keys.layer(2, 5), layer_msg(1))
    a.publish("clock", keys.WORLD_CLOCK, {"tick": 1, "t": 0.1, "mode": "realtime"})
    a.publish_raw("swarm/2/unknown", b"x")
    assert wait_until(lambda: len(got) == 2 and mon.stats.dropped_invalid == 1, 2.0)
    assert got[keys.WORLD_CLOCK]["mode"] == "realtime"


def test_remote_only_drops_own_puts(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    mine: list[int] = []
    everything: list[int] = []
    a.subscribe("layer", keys.ALL_LAYERS, lambda k, m: mine.append(m["tick"]), remote_only=True)
    a.subscribe("layer", keys.ALL_LAYERS, lambda k, m: everything.append(m["tick"]))
    settle()
    a.publish("layer", keys.layer(0, 1), layer_msg(1))
    b.publish("layer", keys.layer(1, 1), layer_msg(2))
    assert wait_until(lambda: sorted(everything) == [1, 2] and mine == [2], 2.0)
    time.sleep(0.1)
    assert mine == [2]


def test_mailbox_keeps_newest_and_wait_wakes_up(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    box = b.mailbox("layer", keys.ALL_LAYERS)
    settle()
    assert not box.wait(lambda m: len(m) > 0, 0.05)
    woke = threading.Event()

    def waiter() -> None:
        if box.wait(lambda m: m.get(keys.layer(1, 1), {}).get("tick") == 9, 3.0):
            woke.set()

    th = threading.Thread(target=waiter)
    th.start()
    for t in range(10):
        a.publish("layer", keys.layer(1, 1), layer_msg(t))
    a.publish("layer", keys.layer(2, 1), layer_msg(100))
    th.join(3.0)
    assert woke.is_set()
    assert wait_until(lambda: len(box.latest()) == 2, 2.0)
    assert box.get(keys.layer(1, 1))["tick"] == 9 and box.get(keys.layer(2, 1))["tick"] == 100
    assert box.get("swarm/99/layer1") is None and box.updates == 11
    box.discard(keys.layer(2, 1))
    assert set(box.latest()) == {keys.layer(1, 1)}


def test_queue_drops_oldest_when_full(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    q = b.queue("layer", keys.ALL_LAYERS, maxsize=3)
    settle()
    for t in range(10):
        a.publish("layer", keys.layer(0, 1), layer_msg(t))
    assert wait_until(lambda: b.stats.received == 10, 2.0)
    items = [q.get_nowait() for _ in range(q.qsize())]
    assert [m["tick"] for _, m in items] == [7, 8, 9]
    assert q.dropped == 7 and b.stats.queue_overflow == 7
    q.close()
    a.publish("layer", keys.layer(0, 1), layer_msg(11))
    time.sleep(0.2)
    assert q.empty()


def test_presence_join_leave_and_history(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    a.declare_presence(keys.presence(4))
    settle()
    joins: list[str] = []
    leaves: list[str] = []
    watch = b.watch_presence(keys.ALL_PRESENCE, joins.append, leaves.append)
    # history=True: the token declared before the watch is reported too.
    assert wait_until(lambda: joins == [keys.presence(4)], 2.0)
    a.declare_presence(keys.presence(5))
    assert wait_until(lambda: b.alive() == {keys.presence(4), keys.presence(5)}, 2.0)
    a.withdraw_presence(keys.presence(5))
    assert wait_until(lambda: leaves == [keys.presence(5)], 2.0)
    assert watch.alive() == {keys.presence(4)}
    t0 = time.monotonic()
    a.close()  # a clean close undeclares its tokens at once
    assert wait_until(lambda: b.alive() == set(), 2.0)
    assert time.monotonic() - t0 < 1.0
    assert sorted(leaves) == [keys.presence(4), keys.presence(5)]


def test_presence_callback_errors_are_contained(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")

    def boom(key: str) -> None:
        raise ValueError("bad callback")

    b.watch_presence(keys.ALL_PRESENCE, on_join=boom)
    a.declare_presence(keys.presence(1))
    assert wait_until(lambda: b.stats.handler_errors == 1, 2.0)
    assert b.alive() == {keys.presence(1)}


def test_close_is_idempotent_and_stops_delivery(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")
    got: list[int] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append(m["tick"]))
    b.close()
    b.close()
    assert b.closed
    with pytest.raises(RuntimeError, match="closed"):
        b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: None)
    a.publish("layer", keys.layer(0, 1), layer_msg(1))
    time.sleep(0.2)
    assert got == []


def test_unknown_kind_fails_at_subscribe(make_bus: Any) -> None:
    with pytest.raises(KeyError, match="valid kinds"):
        make_bus("a").subscribe("lyer", keys.ALL_LAYERS, lambda k, m: None)


def test_context_manager(router: Any) -> None:
    with Bus(router.options(), "cm") as bus:
        bus.declare_presence(keys.presence(0))
    assert bus.closed
