"""NeighbourTable: unit delay, radius, removal, real-time age window, races with fast senders."""

from __future__ import annotations

import threading

import numpy as np

from comms.neighbours import NeighbourTable

L = 5


def send_all(table: NeighbourTable, sender: int, tick: int, pos: list[float], g: int = 5) -> None:
    for k in range(1, L + 1):
        table.update(sender, k, tick, np.array(pos), np.full(g, 10 * tick + k, np.float32))


def test_unit_delay_uses_previous_tick_only() -> None:
    t = NeighbourTable()
    send_all(t, 1, 4, [1, 0, 0])
    assert set(t.neighbours(0, np.zeros(3), 5.0, tick=5)) == {1}
    n = t.neighbours(0, np.zeros(3), 5.0, tick=5)[1]
    assert n.ticks == (4,) * L and n.features.shape == (L, 5)
    assert np.array_equal(n.features[:, 0], [41, 42, 43, 44, 45]) and n.distance == 1.0
    assert t.neighbours(0, np.zeros(3), 5.0, tick=4) == {}  # same-tick messages are not used
    assert t.neighbours(0, np.zeros(3), 5.0, tick=6) == {}  # too old for the strict unit delay


def test_fast_sender_does_not_hide_its_previous_tick() -> None:
    # Sender 1 already sent tick 5 while we still plan tick 5: its tick-4 messages must still be used.
    t = NeighbourTable()
    send_all(t, 1, 4, [1, 0, 0])
    send_all(t, 1, 5, [2, 0, 0])
    n = t.neighbours(0, np.zeros(3), 5.0, tick=5)[1]
    assert n.ticks == (4,) * L and n.position[0] == 1.0
    assert t.neighbours(0, np.zeros(3), 5.0, tick=6)[1].ticks == (5,) * L


def test_radius_own_id_and_incomplete_senders() -> None:
    t = NeighbourTable()
    send_all(t, 0, 9, [0, 0, 0])  # ourselves
    send_all(t, 1, 9, [3, 0, 0])
    send_all(t, 2, 9, [0, 4.01, 0])
    for k in range(1, L):  # sender 3 misses layer 5
        t.update(3, k, 9, np.zeros(3), np.zeros(5))
    got = t.neighbours(0, np.zeros(3), 4.0, tick=10)
    assert set(got) == {1}
    assert set(t.neighbours(0, np.zeros(3), 4.5, tick=10)) == {1, 2}


def test_remove() -> None:
    t = NeighbourTable()
    send_all(t, 1, 1, [1, 0, 0])
    send_all(t, 2, 1, [1, 0, 0])
    t.remove(1)
    assert set(t.neighbours(0, np.zeros(3), 5.0, tick=2)) == {2}
    assert t.senders() == {2}
    t.remove(42)  # unknown sender: nothing to do


def test_realtime_age_window_newest_wins() -> None:
    t = NeighbourTable(max_age_ticks=3)
    for k in range(1, L + 1):
        t.update(1, k, 7 if k < 3 else 8, np.zeros(3), np.full(5, k, np.float32))
    n = t.neighbours(0, np.zeros(3), 1.0, tick=10)[1]
    assert n.ticks == (7, 7, 8, 8, 8)
    assert t.neighbours(0, np.zeros(3), 1.0, tick=11) == {}  # layer 1 (tick 7) is now 4 ticks old
    assert set(t.neighbours(0, np.zeros(3), 1.0, tick=11, max_age_ticks=4)) == {1}


def test_history_is_bounded_and_late_messages_counted() -> None:
    t = NeighbourTable(history=2)
    for tick in range(10):
        send_all(t, 1, tick, [0, 0, 0])
    send_all(t, 1, 3, [0, 0, 0])  # long gone
    assert t.counts["late"] == L
    assert len(t._msgs[(1, 1)]) == 2


def test_inconsistent_feature_sizes_skip_the_sender() -> None:
    t = NeighbourTable()
    send_all(t, 1, 1, [0, 0, 0])
    t.update(1, 3, 1, np.zeros(3), np.zeros(7))
    send_all(t, 2, 1, [0, 0, 0])
    assert set(t.neighbours(0, np.zeros(3), 1.0, tick=2)) == {2}
    assert t.counts["inconsistent"] == 1


def test_thread_safe_under_concurrent_updates() -> None:
    t = NeighbourTable()
    stop = threading.Event()

    def writer(sender: int) -> None:
        tick = 0
        while not stop.is_set():
            send_all(t, sender, tick, [0.1 * sender, 0, 0])
            tick += 1

    threads = [threading.Thread(target=writer, args=(s,)) for s in range(1, 5)]
    for th in threads:
        th.start()
    try:
        for tick in range(1, 300):
            for n in t.neighbours(0, np.zeros(3), 10.0, tick=tick, max_age_ticks=10**6).values():
                assert n.features.shape == (L, 5)
    finally:
        stop.set()
        for th in threads:
            th.join()
