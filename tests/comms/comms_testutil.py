"""Small helpers shared by the comms tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(predicate: Callable[[], bool], timeout: float, step: float = 0.01) -> bool:
    """Poll a condition owned by the test (not by the code under test) until it holds or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


def settle(seconds: float = 0.3) -> None:
    """Zenoh propagates subscriber declarations asynchronously: give them a moment before publishing."""
    time.sleep(seconds)
