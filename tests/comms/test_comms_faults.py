"""The receiver-side fault layer (comms/faults.py) over a real loopback router: loss per key class,
delay, seeded drop patterns, and no gate at all when faults are off."""

from __future__ import annotations

import argparse
import threading
import time
from typing import Any

import numpy as np
import pytest
from comms_testutil import settle, wait_until

from comms import keys
from comms.faults import (
    FaultConfig,
    FaultGate,
    GilbertElliott,
    LinkFault,
    Partition,
    add_fault_args,
    faults_from_args,
)
from comms.session import ZenohOptions, add_zenoh_args


def layer_msg(tick: int) -> dict[str, Any]:
    return {"tick": tick, "position": np.array([1.0, 2.0, 3.0]), "features": np.full(5, tick, np.float32)}


def clock_msg(tick: int) -> dict[str, Any]:
    return {"tick": tick, "t": tick / 10, "mode": "simtime"}


def test_loss_one_drops_its_class_and_only_it(make_bus: Any) -> None:
    a = make_bus("a")
    b = make_bus("b", faults=FaultConfig.uniform(loss=1.0, classes=["layer"]))
    layers: list[int] = []
    clocks: list[int] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: layers.append(m["tick"]))
    b.subscribe("clock", keys.WORLD_CLOCK, lambda k, m: clocks.append(m["tick"]))
    anything: list[str] = []
    b.subscribe(None, keys.ALL, lambda k, m: anything.append(k))  # a monitor: classes per key
    settle()
    for t in range(20):
        a.publish("layer", keys.layer(1, 1), layer_msg(t))
        a.publish("clock", keys.WORLD_CLOCK, clock_msg(t))
    assert wait_until(lambda: len(clocks) == 20 and len(anything) == 20, 3.0)
    settle(0.2)
    assert layers == [] and set(anything) == {keys.WORLD_CLOCK}
    assert b.stats.fault_dropped == 40 and b.stats.received == 40  # 20 clocks on two subscriptions


def test_delay_holds_each_message_at_least_that_long(make_bus: Any) -> None:
    delay_ms = 80.0
    a = make_bus("a")
    b = make_bus("b", faults=FaultConfig.uniform(delay_ms=delay_ms, jitter_ms=20.0, classes=["layer"]))
    sent_at: dict[int, float] = {}
    latency_ms: dict[int, float] = {}
    on: list[str] = []
    b.subscribe(
        "layer",
        keys.ALL_LAYERS,
        lambda k, m: (
            latency_ms.__setitem__(m["tick"], (time.monotonic() - sent_at[m["tick"]]) * 1e3),
            on.append(threading.current_thread().name),
        ),
    )
    settle()
    for t in range(10):
        sent_at[t] = time.monotonic()
        a.publish("layer", keys.layer(2, 3), layer_msg(t))
        time.sleep(0.005)
    assert wait_until(lambda: len(latency_ms) == 10, 3.0)
    assert min(latency_ms.values()) >= delay_ms, latency_ms
    assert max(latency_ms.values()) < delay_ms + 20.0 + 200.0  # jitter, plus a loaded 2-core box
    assert b.stats.fault_delayed == 10 and set(on) == {f"bus-b-faults-{keys.ALL_LAYERS}"}


def test_delayed_messages_keep_each_keys_order(make_bus: Any) -> None:
    a = make_bus("a")
    b = make_bus("b", faults=FaultConfig.uniform(delay_ms=5.0, jitter_ms=50.0, classes=["layer"]))
    got: list[int] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append(m["tick"]))
    settle()
    for t in range(30):
        a.publish("layer", keys.layer(0, 1), layer_msg(t))
    assert wait_until(lambda: len(got) == 30, 3.0)
    assert got == list(range(30))


def _drop_pattern(make_bus: Any, seed: int, receiver: str) -> list[int]:
    a = make_bus(f"a-{seed}-{receiver}")
    b = make_bus(receiver, faults=FaultConfig.uniform(loss=0.5, classes=["layer"], seed=seed))
    got: list[int] = []
    b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append(m["tick"]))
    settle()
    for t in range(60):
        a.publish("layer", keys.layer(4, 2), layer_msg(t))
    assert wait_until(lambda: b.stats.received + b.stats.fault_dropped == 60, 3.0)
    a.close()
    b.close()
    return sorted(set(range(60)) - set(got))


def test_same_seed_same_drops_other_seed_or_process_other_drops(make_bus: Any) -> None:
    first = _drop_pattern(make_bus, 7, "agent-1")
    assert 10 < len(first) < 50  # loss 0.5 on 60 messages
    assert _drop_pattern(make_bus, 7, "agent-1") == first
    assert _drop_pattern(make_bus, 8, "agent-1") != first
    assert _drop_pattern(make_bus, 7, "agent-2") != first


def test_off_means_no_gate_no_thread_handler_on_the_delivery_thread(make_bus: Any) -> None:
    a, b = make_bus("a"), make_bus("b")  # default options: faults off
    assert not b.opts.faults.active
    on: list[str] = []
    sub = b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: on.append(threading.current_thread().name))
    assert sub._gate is None
    settle()
    a.publish("layer", keys.layer(1, 1), layer_msg(1))
    assert wait_until(lambda: len(on) == 1, 2.0)
    assert on == [f"bus-b-{keys.ALL_LAYERS}"]  # the subscription's own delivery thread, as before
    assert not any("faults" in t.name for t in threading.enumerate())
    # A subscription whose kind is not faulted gets no gate either.
    c = make_bus("c", faults=FaultConfig.uniform(loss=0.5, classes=["traj"]))
    assert c.subscribe("layer", keys.ALL_LAYERS, lambda k, m: None)._gate is None


def test_a_loss_only_gate_starts_no_thread() -> None:
    got: list[str] = []
    gate = FaultGate(FaultConfig.uniform(loss=0.3), "x", lambda k, m: got.append(k))
    for i in range(50):
        gate.offer("scan", f"swarm/{i}/scan", {})
    assert gate._thread is None and len(got) + gate.dropped == 50 and gate.dropped > 0


def test_closing_a_subscription_stops_its_delayed_deliveries(make_bus: Any) -> None:
    a = make_bus("a")
    b = make_bus("b", faults=FaultConfig.uniform(delay_ms=300.0, classes=["layer"]))
    got: list[int] = []
    sub = b.subscribe("layer", keys.ALL_LAYERS, lambda k, m: got.append(m["tick"]))
    settle()
    a.publish("layer", keys.layer(1, 1), layer_msg(1))
    assert wait_until(lambda: b.stats.fault_delayed == 1, 2.0)
    sub.close()
    time.sleep(0.5)
    assert got == []


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"loss": 1.5}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"delay_ms": -1.0}, "delay_ms"),
        ({"jitter_ms": -5.0}, "jitter_ms"),
        ({"delay_ms": float("nan")}, "delay_ms"),
    ],
)
def test_bad_values_are_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LinkFault(**kwargs)


def test_unknown_class_is_refused() -> None:
    with pytest.raises(ValueError, match="among"):
        FaultConfig.uniform(loss=0.1, classes=["layer", "poses"])


@pytest.mark.parametrize(
    "argv",
    [
        ["--loss", "2"],
        ["--loss", "x"],
        ["--delay-ms", "-3"],
        ["--jitter-ms", "-1"],
        ["--fault-keys", "lidar"],
    ],
)
def test_bad_flags_exit_with_a_usage_error(argv: list[str], capsys: Any) -> None:
    parser = add_fault_args(argparse.ArgumentParser())
    with pytest.raises(SystemExit) as info:
        parser.parse_args(argv)
    assert info.value.code == 2


def test_flags_round_trip_through_zenoh_options() -> None:
    parser = add_zenoh_args(argparse.ArgumentParser())
    ns = parser.parse_args(
        ["--delay-ms", "50", "--jitter-ms", "10", "--loss", "0.1", "--fault-keys", "traj,layer"]
    )
    opts = ZenohOptions.from_args(ns)
    assert opts.faults == FaultConfig.uniform(50, 10, 0.1, ["layer", "traj"], seed=0)
    again = ZenohOptions.from_args(parser.parse_args(opts.to_argv()))
    assert again.faults == opts.faults
    assert ZenohOptions.from_args(parser.parse_args([])).faults == FaultConfig()  # off by default
    assert ZenohOptions().to_argv() == ZenohOptions.from_args(parser.parse_args([])).to_argv()
    assert faults_from_args(parser.parse_args(["--loss", "0.2"]), default_seed=5).seed == 5


# --- Gilbert-Elliott (bursty) loss ----------------------------------------------------------------


def _losses(config: FaultConfig, receiver: str = "agent-1", key: str = "swarm/2/layer1", n: int = 20000):
    gate = FaultGate(config, receiver, lambda k, m: None)
    return [not gate.offer("layer", key, layer_msg(i)) for i in range(n)]


def _mean_burst(lost: list[bool]) -> float:
    bursts, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    return sum(bursts) / len(bursts)


def test_gilbert_elliott_keeps_the_mean_loss_in_longer_bursts() -> None:
    ge = GilbertElliott.from_mean(0.1, 5.0)
    assert ge.mean_loss == pytest.approx(0.1) and ge.mean_burst == pytest.approx(5.0)
    bursty = _losses(FaultConfig.uniform(gilbert_elliott=ge, classes=["layer"], seed=3))
    bernoulli = _losses(FaultConfig.uniform(loss=0.1, classes=["layer"], seed=3))
    assert sum(bursty) / len(bursty) == pytest.approx(0.1, abs=0.02)
    assert sum(bernoulli) / len(bernoulli) == pytest.approx(0.1, abs=0.01)
    assert _mean_burst(bursty) == pytest.approx(5.0, rel=0.2)
    assert _mean_burst(bernoulli) < 1.3  # 1 / (1 - 0.1) for independent drops


def test_gilbert_elliott_is_seeded_per_key_and_receiver() -> None:
    config = FaultConfig.uniform(gilbert_elliott=GilbertElliott(0.05, 0.3), classes=["layer"], seed=1)
    first = _losses(config, n=2000)
    assert first == _losses(config, n=2000)
    assert first != _losses(config, receiver="agent-2", n=2000)
    assert first != _losses(config, key="swarm/3/layer1", n=2000)
    assert first != _losses(FaultConfig.uniform(gilbert_elliott=GilbertElliott(0.05, 0.3), seed=2), n=2000)


def test_general_gilbert_elliott_loses_in_both_states() -> None:
    ge = GilbertElliott(0.1, 0.1, loss_good=0.2, loss_bad=0.6)  # half the time in each state
    lost = _losses(FaultConfig.uniform(gilbert_elliott=ge, classes=["layer"]))
    assert ge.mean_loss == pytest.approx(0.4)
    assert sum(lost) / len(lost) == pytest.approx(0.4, abs=0.03)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: GilbertElliott(0.0, 0.5), "p_bad and p_good must be > 0"),
        (lambda: GilbertElliott(0.1, 1.5), "p_good"),
        (lambda: GilbertElliott(0.1, 0.5, loss_bad=2.0), "loss_bad"),
        (lambda: GilbertElliott.from_mean(0.8, 1.0), "impossible"),
        (lambda: GilbertElliott.from_mean(0.1, 0.5), "burst length must be >= 1"),
        (lambda: LinkFault(loss=0.1, gilbert_elliott=GilbertElliott(0.1, 0.5)), "not both"),
    ],
)
def test_bad_gilbert_elliott_values_are_refused(make: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


# --- partitions -----------------------------------------------------------------------------------


def test_partition_syntax_and_sides() -> None:
    p = Partition.parse("0-3|4-7@5:10")
    assert p == Partition.parse("4-7/0-3@5.0:10") and p.groups == (
        frozenset(range(4)),
        frozenset(range(4, 8)),
    )
    assert p.separates(0, 4) and not p.separates(1, 3) and p.separates(7, 9)  # 9: the rest, a side too
    assert not p.separates(8, 9)
    assert p.covers(5.0) and p.covers(14.99) and not p.covers(15.0) and not p.covers(4.99)
    assert Partition.parse(p.to_text()) == p
    alone = Partition.parse("2,5@0:1")
    assert alone.separates(2, 0) and not alone.separates(2, 5)


@pytest.mark.parametrize(
    "text, match",
    [
        ("0-3|4-7", "GROUPS@START:DURATION"),
        ("0-3|4-7@5", "GROUPS@START:DURATION"),
        ("0-3|x@5:10", "'x' in 'x' is not a number or a range"),
        ("3-1@0:1", "runs backwards"),
        ("0-3|3-5@0:1", "agents 3 are in two groups"),
        ("0-3@-1:1", "start"),
        ("0-3@1:0", "duration"),
        ("0-3@a:1", "must be seconds"),
    ],
)
def test_bad_partitions_are_refused_naming_the_problem(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Partition.parse(text)


def test_a_partition_cuts_agent_messages_across_sides_inside_its_window_only() -> None:
    hz = 10.0
    config = FaultConfig(partitions=(Partition.parse("0-1/2-3@1:2"),), tick_hz=hz)  # ticks 10..29
    got: list[tuple[str, int]] = []
    to_agent_0 = FaultGate(config, "agent-0", lambda k, m: got.append((k, m["tick"])))
    for tick in range(40):
        for key, kind in ((keys.layer(2, 1), "layer"), (keys.layer(1, 1), "layer"), (keys.traj(3), "traj")):
            to_agent_0.offer(kind, key, {"tick": tick})
    from_2 = sorted(t for k, t in got if k == keys.layer(2, 1))
    assert from_2 == [*range(10), *range(30, 40)]  # cut from 1 s (tick 10) to 3 s (tick 30)
    assert len([t for k, t in got if k == keys.layer(1, 1)]) == 40  # same side: untouched
    assert len([t for k, t in got if k == keys.traj(3)]) == 20
    assert to_agent_0.partitioned == to_agent_0.dropped == 40
    # The world and monitors are on no side; scans come from the world.
    at_world = FaultGate(config, "world", lambda k, m: got.append((k, m["tick"])))
    assert all(at_world.offer("traj", keys.traj(2), {"tick": t}) for t in range(40))
    assert config.for_kind("scan") is None and config.for_kind("layer") is not None


def test_a_partition_needs_the_tick_rate_and_rides_the_flags() -> None:
    with pytest.raises(ValueError, match="tick_hz"):
        FaultConfig(partitions=(Partition.parse("0@0:1"),))
    parser = add_zenoh_args(argparse.ArgumentParser())
    ns = parser.parse_args(["--partition", "0-3|4-7@5:10", "--partition", "1@0:2", "--loss", "0.1",
                            "--loss-burst", "4"])  # fmt: skip
    config = faults_from_args(ns, default_seed=4, default_tick_hz=15.0)
    assert len(config.partitions) == 2 and config.tick_hz == 15.0 and config.seed == 4
    assert config.per_class["layer"].gilbert_elliott == GilbertElliott.from_mean(0.1, 4)
    again = ZenohOptions.from_args(parser.parse_args(ZenohOptions(faults=config).to_argv()))
    assert again.faults == config
    assert "partition 0-3 | 4-7" in config.describe() and "bursts of 4" in config.describe()
    assert config.as_dict()["partitions"][0] == {"groups": [[0, 1, 2, 3], [4, 5, 6, 7]],
                                                 "start_s": 5.0, "duration_s": 10.0}  # fmt: skip


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--loss-burst", "4"], "--loss-burst needs --loss"),
        (["--gilbert-elliott", "0.1,0.5", "--loss", "0.1"], "without --loss"),
        (["--loss", "0.9", "--loss-burst", "1"], "impossible"),
    ],
)
def test_flags_that_do_not_go_together_are_refused(argv: list[str], match: str) -> None:
    ns = add_fault_args(argparse.ArgumentParser()).parse_args(argv)
    with pytest.raises(ValueError, match=match):
        faults_from_args(ns)


@pytest.mark.parametrize(
    "argv",
    [["--partition", "0-3"], ["--gilbert-elliott", "0.1"], ["--loss-burst", "0.5"], ["--fault-tick-hz", "0"]],
)
def test_bad_new_flags_exit_with_a_usage_error(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as info:
        add_fault_args(argparse.ArgumentParser()).parse_args(argv)
    assert info.value.code == 2


def test_a_partition_only_config_cuts_over_a_real_router(make_bus: Any) -> None:
    config = FaultConfig(partitions=(Partition.parse("0@0:1000"),), tick_hz=15.0)  # 0 alone
    sender = make_bus("agent-1")
    same_side = make_bus("agent-2", faults=config)  # with the rest, as 1 is
    other_side = make_bus("agent-0", faults=config)
    heard: dict[str, list[int]] = {"agent-0": [], "agent-2": []}
    for bus in (same_side, other_side):
        bus.subscribe("layer", keys.ALL_LAYERS, lambda k, m, n=bus.name: heard[n].append(m["tick"]))
    settle()
    for t in range(10):
        sender.publish("layer", keys.layer(1, 1), layer_msg(t))
    assert wait_until(lambda: len(heard["agent-2"]) == 10, 3.0)
    settle(0.2)
    assert heard["agent-0"] == [] and other_side.stats.fault_dropped == 10
