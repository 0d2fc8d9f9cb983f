"""The 3D view's presence token (`keys.VIEWER_PRESENCE`): the live viewer holds it once it has subscribed,
the launcher waits for it before the world starts (launch/viewing/live.py `wait_for_viewer`, used by
launch/run/run.py), and a secured run's ACL lets the monitor's user hold that token, no other user hold
it, and the monitor nothing more. A real router on loopback with a run's credentials (comms/security.py);
no rerun-sdk needed (the view's drawing is stood in for)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh

from comms import codec, keys
from comms.bus import Bus
from comms.security import LAUNCHER_USER, MONITOR_USER, WORLD_USER, RunSecurity, access_control, agent_user
from comms.session import Router, ZenohOptions
from launch.viewing.live import LiveStats, view_live, wait_for_viewer


def wait_until(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.fixture
def secured(tmp_path) -> Iterator[RunSecurity]:
    """A run's credentials and its router, as launch/swarm.py makes them (2 agents)."""
    sec = RunSecurity.mint(tmp_path / "run", 2)
    with Router(settings=sec.router_settings()) as router:
        sec.write_client_configs(router.endpoint)
        yield sec


@pytest.fixture
def buses() -> Iterator[list[Bus]]:
    opened: list[Bus] = []
    yield opened
    for bus in opened:
        bus.close()


def as_user(sec: RunSecurity, user: str) -> ZenohOptions:
    return ZenohOptions(config_path=str(sec.config_path(user)))


class Drawn:
    """Stands in for SwarmViz: the keys the live view handed it."""

    def __init__(self) -> None:
        self.keys: list[str] = []

    def handle(self, key: str, msg: dict) -> None:
        self.keys.append(key)


def poses(tick: int) -> dict:
    return {
        "tick": tick,
        "t": tick / 15,
        "ids": np.arange(2),
        "positions": np.zeros((2, 3)),
        "velocities": np.zeros((2, 3)),
        "statuses": ["flying", "flying"],
    }


def test_the_acl_gives_the_monitor_the_viewers_tokens_and_nothing_else() -> None:
    acl = access_control(3, {"b": [2]})
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p["rules"] for p in acl["policies"]}
    assert policies[MONITOR_USER] == ["receive", "subscribe", "viewer-presence", "foxglove-presence"]
    assert rules["viewer-presence"] == {
        "id": "viewer-presence",
        "permission": "allow",
        "flows": ["ingress"],
        "messages": ["liveliness_token"],
        "key_exprs": [keys.VIEWER_PRESENCE],
    }
    # No other user's own rules reach the viewer's key, and it is no agent's or the world's.
    viewer = zenoh.KeyExpr(keys.VIEWER_PRESENCE)
    for user, rids in policies.items():
        own = [rules[r] for r in rids if r not in ("receive", "subscribe")]
        reaches = [r["id"] for r in own if any(zenoh.KeyExpr(k).intersects(viewer) for k in r["key_exprs"])]
        assert reaches == (["viewer-presence"] if user == MONITOR_USER else []), user
    assert not keys.is_agent_key(keys.VIEWER_PRESENCE) and keys.agent_ids([keys.VIEWER_PRESENCE]) == set()


def test_the_launcher_sees_the_viewers_token_once_it_has_subscribed(secured, buses) -> None:
    launcher = Bus(as_user(secured, LAUNCHER_USER), "launcher")
    world = Bus(as_user(secured, WORLD_USER), "world")
    buses += [launcher, world]
    drawn, stop, stats = Drawn(), threading.Event(), []

    def live() -> None:
        stats.append(view_live(as_user(secured, MONITOR_USER), drawn, duration_s=60, stop=stop, quiet=True))

    viewer = threading.Thread(target=live)
    assert not wait_for_viewer(launcher, 0.3)  # no viewer yet: the wait times out
    viewer.start()
    try:
        assert wait_for_viewer(launcher, 20.0, running=viewer.is_alive)
        # Subscribed by then: what the world sends first, once, is drawn (the run misses nothing).
        world.publish("poses", keys.WORLD_POSES, poses(0))
        assert wait_until(lambda: keys.WORLD_POSES in drawn.keys, 10.0), drawn.keys
        world.publish("result", keys.WORLD_RESULT, {"json": "{}"})
        viewer.join(timeout=10.0)  # it stops at the world's result, and its token goes with it
        assert not viewer.is_alive()
    finally:
        stop.set()
        viewer.join(timeout=10.0)
    assert isinstance(stats[0], LiveStats) and stats[0].got_result
    assert wait_until(lambda: keys.VIEWER_PRESENCE not in launcher.alive(), 5.0)
    # A viewer that is gone before it subscribes ends the wait at once.
    t0 = time.monotonic()
    assert not wait_for_viewer(launcher, 20.0, running=lambda: False)
    assert time.monotonic() - t0 < 5.0


def test_no_one_else_holds_the_viewers_token_and_the_monitor_nothing_more(secured, buses) -> None:
    watcher = Bus(as_user(secured, LAUNCHER_USER), "watcher")
    buses.append(watcher)
    presence = watcher.watch_presence(keys.ALL)
    puts: list[str] = []
    sub = watcher.session.declare_subscriber(keys.ALL, lambda sample: puts.append(str(sample.key_expr)))
    try:
        # Everyone but the monitor tries the viewer's token; the monitor tries tokens and puts not its own.
        for user in (agent_user(1), WORLD_USER, LAUNCHER_USER):
            bus = Bus(as_user(secured, user), f"not-a-viewer-{user}")
            buses.append(bus)
            bus.declare_presence(keys.VIEWER_PRESENCE)
        monitor = Bus(as_user(secured, MONITOR_USER), "monitor")
        buses.append(monitor)
        for key in (keys.presence(1), keys.WORLD_PRESENCE):
            monitor.declare_presence(key)
        traj = {"tick": 0, "t0": 0.0, "duration": 1.0, "control_points": np.zeros((10, 3))}
        traj |= {"status": "ok", "plan_ms": 666.0}
        # The controls: agent 0's own token and trajectory get through.
        agent = Bus(as_user(secured, agent_user(0)), "agent-0")
        buses.append(agent)
        agent.declare_presence(keys.presence(0))
        for _ in range(20):
            monitor.publish_raw(keys.VIEWER_PRESENCE, b"not a message")
            monitor.publish("traj", keys.traj(1), traj)
            agent.publish("traj", keys.traj(0), traj)
            time.sleep(0.01)
        assert wait_until(lambda: keys.presence(0) in presence.alive() and keys.traj(0) in puts, 10.0)
        time.sleep(0.5)  # what the router would have let through has had its time
        assert presence.alive() == {keys.presence(0)}, presence.alive()
        assert set(puts) == {keys.traj(0)}, set(puts)
        # The monitor's own viewer token does.
        monitor.declare_presence(keys.VIEWER_PRESENCE)
        assert wait_until(lambda: keys.VIEWER_PRESENCE in presence.alive(), 10.0)
    finally:
        sub.undeclare()
    assert codec.encode("traj", traj)  # the refused put was a well-formed message, not garbage
