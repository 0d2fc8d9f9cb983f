"""Fixtures for comms tests: a loopback router per test, and Buses and probe processes always cleaned up."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from comms import probe
from comms.bus import Bus
from comms.session import Router, ZenohOptions


@pytest.fixture
def router() -> Iterator[Router]:
    with Router() as r:
        yield r


@pytest.fixture
def make_bus(router: Router) -> Iterator[Callable[..., Bus]]:
    """make_bus(name, router=None, **opts) -> an open Bus on the test's router (or another one)."""
    buses: list[Bus] = []

    def make(name: str, on: Router | None = None, **overrides: object) -> Bus:
        bus = Bus((on or router).options(**overrides), name)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.close()


@pytest.fixture
def spawn_probe() -> Iterator[Callable[..., object]]:
    """spawn_probe(role, opts, *args) -> a probe process in its own group, killed at teardown."""
    procs = []

    def spawn(role: str, opts: ZenohOptions, *args: str):  # type: ignore[no-untyped-def]
        proc = probe.spawn(role, opts, *args)
        procs.append(proc)
        return proc

    yield spawn
    for proc in procs:
        probe.stop(proc)
