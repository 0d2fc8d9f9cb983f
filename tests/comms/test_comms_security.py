"""Per-run credentials and the router's ACL (comms/security.py), against a real router on loopback with
intruders in real processes (`python -m comms.probe spoof|presence` with some run user's config file)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from comms_testutil import settle, wait_until

from comms import keys, probe
from comms.bus import Bus
from comms.security import (
    LAUNCHER_USER,
    MONITOR_USER,
    UPSTREAM_SUBJECT,
    WORLD_USER,
    RunSecurity,
    access_control,
    agent_user,
    host_access_control,
    write_client_config,
)
from comms.session import Router, ZenohOptions, open_session

ROOT = Path(__file__).resolve().parents[2]
N_AGENTS = 5


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[tuple[Router, RunSecurity]]:
    """A run's credentials and its router, as launch/swarm.py makes them."""
    sec = RunSecurity.mint(tmp_path / "run", N_AGENTS)
    with Router(settings=sec.router_settings()) as router:
        sec.write_client_configs(router.endpoint)
        yield router, sec


def as_user(sec: RunSecurity, user: str) -> ZenohOptions:
    return ZenohOptions(config_path=str(sec.config_path(user)))


@pytest.fixture
def buses() -> Iterator[list[Bus]]:
    opened: list[Bus] = []
    yield opened
    for bus in opened:
        bus.close()


def test_acl_block_lets_each_user_publish_only_its_own_keys() -> None:
    acl = access_control(2)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policy = {p["id"]: p["rules"] for p in acl["policies"]}
    assert set(policy) == {"agent-0", "agent-1", WORLD_USER, LAUNCHER_USER, MONITOR_USER}
    assert all(r["permission"] == "allow" for r in acl["rules"])  # default deny does the rest
    puts = {
        user: sorted(k for rid in rids if "put" in rules[rid]["messages"] and "ingress" in rules[rid]["flows"]
                     for k in rules[rid]["key_exprs"])
        for user, rids in policy.items()
    }  # fmt: skip
    assert puts["agent-1"] == ["swarm/1/layer$*", "swarm/1/traj"]
    assert puts[WORLD_USER] == ["swarm/*/scan", "swarm/world/**"]
    assert puts[LAUNCHER_USER] == ["swarm/launch/**"]
    assert puts[MONITOR_USER] == []
    with pytest.raises(ValueError, match="n_agents"):
        access_control(-1)


def _put_keys(acl: dict) -> dict[str, list[str]]:
    """Subject -> the key expressions its rules let it put (ingress) at that router."""
    rules = {r["id"]: r for r in acl["rules"]}
    puts = {rid for rid, r in rules.items() if "put" in r["messages"] and "ingress" in r["flows"]}
    return {
        p["id"]: [k for rid in p["rules"] if rid in puts for k in rules[rid]["key_exprs"]]
        for p in acl["policies"]
    }


def _reaches(key_exprs: list[str], key: str) -> bool:
    return any(zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key)) for k in key_exprs)


@pytest.mark.parametrize("notice", [keys.LAUNCH_KILLS, keys.LAUNCH_STOPS])
def test_only_the_launcher_may_put_its_notices(notice: str) -> None:
    # At the run's router (with a remote host b): the launcher, and no other user, the host's router
    # user included.
    puts = _put_keys(access_control(4, {"b": [2, 3]}))
    assert {user for user, exprs in puts.items() if _reaches(exprs, notice)} == {LAUNCHER_USER}
    # At a host's router: only the link from the run's router brings one in (its launcher's, checked
    # there); the host's own launcher and agents may not put it.
    puts = _put_keys(host_access_control([2, 3], "abc123"))
    assert {user for user, exprs in puts.items() if _reaches(exprs, notice)} == {UPSTREAM_SUBJECT}
    assert set(puts) == {LAUNCHER_USER, UPSTREAM_SUBJECT, "agent-2", "agent-3"}
    # Everyone may subscribe to it (a host's launcher does, at its own router).
    subscribe = next(r for r in access_control(4)["rules"] if r["id"] == "subscribe")
    assert "declare_subscriber" in subscribe["messages"] and _reaches(subscribe["key_exprs"], notice)


def test_minted_files_are_private_and_load_as_zenoh_configs(tmp_path: Path) -> None:
    sec = RunSecurity.mint(tmp_path / "run", 3)
    sec.write_client_configs("tcp/127.0.0.1:7447")
    assert stat.S_IMODE(os.stat(sec.secrets_dir).st_mode) == 0o700
    lines = sec.dictionary_path.read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(
        ["agent-0", "agent-1", "agent-2", WORLD_USER, LAUNCHER_USER, MONITOR_USER]
    )
    assert len({line.split(":")[1] for line in lines}) == len(lines)  # a password per user
    for user in sec.passwords:
        path = sec.config_path(user)
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600, path
        opts = ZenohOptions(config_path=str(path))
        assert opts.user() == user and opts.endpoints() == ["tcp/127.0.0.1:7447"]
        conf = opts.to_config()
        assert conf.get_json("mode") == '"client"' and conf.get_json("listen/endpoints") == "[]"
    assert stat.S_IMODE(os.stat(sec.dictionary_path).st_mode) == 0o600
    assert sec.monitor_config_path == tmp_path / "run" / "monitor.json5"
    assert sec.passwords[MONITOR_USER] not in repr(sec)
    with pytest.raises(KeyError, match="agent-7"):
        sec.config_path("agent-7")


def test_a_missing_config_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "run" / "monitor.json5"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        open_session(ZenohOptions(config_path=str(missing)))
    sec = RunSecurity.mint(tmp_path / "other", 1)
    sec.dictionary_path.unlink()
    with pytest.raises(RuntimeError, match="users.txt"):
        sec.router_settings()


def test_a_client_without_valid_credentials_cannot_connect(secured, tmp_path: Path) -> None:
    router, sec = secured
    with pytest.raises(ConnectionError, match="without credentials"):
        open_session(ZenohOptions(connect=[router.endpoint], mode="client"))
    wrong = write_client_config(tmp_path / "wrong.json5", router.endpoint, agent_user(3), "guessed", "test")
    with pytest.raises(ConnectionError, match="agent-3.*wrong.json5"):
        open_session(ZenohOptions(config_path=str(wrong)))
    unknown = write_client_config(tmp_path / "eve.json5", router.endpoint, "eve", "x", "test")
    with pytest.raises(ConnectionError, match="eve"):
        open_session(ZenohOptions(config_path=str(unknown)))
    # A real process: the intruder probe without credentials exits at once, saying why.
    proc = subprocess.run(
        [sys.executable, "-m", "comms.probe", "spoof", "--id", "3", "--connect", router.endpoint,
         "--zenoh-mode", "client"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode != 0 and "cannot connect" in proc.stderr and "ready" not in proc.stdout
    # A peer is not refused at open (peers retry in the background) but never joins: no router, and
    # what it puts reaches no one.
    world = Bus(as_user(sec, WORLD_USER), "world")
    try:
        got: list[str] = []
        world.subscribe(None, keys.ALL, lambda key, msg: got.append(key))
        peer = open_session(ZenohOptions(connect=[router.endpoint]))
        try:
            settle()
            assert list(peer.info.routers_zid()) == []
            peer.put(keys.traj(3), b"x")
            time.sleep(0.5)
        finally:
            peer.close()
        assert got == []
    finally:
        world.close()


def test_a_monitor_can_subscribe_but_its_puts_never_reach_the_world(secured, buses) -> None:
    router, sec = secured
    world = Bus(as_user(sec, WORLD_USER), "world")
    buses.append(world)
    trajs = world.queue("traj", keys.ALL_TRAJS, maxsize=10_000)
    monitor = Bus(as_user(sec, MONITOR_USER), "monitor")
    buses.append(monitor)
    seen_by_monitor = monitor.mailbox("traj", keys.ALL_TRAJS)
    settle()
    # Nothing from the router's admin space (queries are denied; a session answers for itself only).
    replies = [str(r.ok.key_expr) for r in monitor.session.get("@/**", timeout=1.0) if r.ok is not None]
    assert replies and not [k for k in replies if k.startswith(f"@/{router.session.zid()}/")], replies
    intruder = probe.spawn("spoof", as_user(sec, MONITOR_USER), "--id", "3", "--hz", "200", "--count", "0",
                           "--mark", "666")  # fmt: skip
    agent = probe.spawn("spoof", as_user(sec, agent_user(3)), "--id", "3", "--hz", "50", "--count", "0",
                        "--mark", "3")  # fmt: skip
    try:
        marks: list[float] = []

        def received(n: int) -> bool:
            while not trajs.empty():
                marks.append(trajs.get_nowait()[1]["plan_ms"])
            return marks.count(3.0) >= n

        # The agent's own messages arrive (the path works) while the intruder sends 4x as many.
        assert wait_until(lambda: received(50), 20.0), probe.stderr_of(agent)
        assert "spoof: sent" in probe.stderr_of(intruder)  # it has been sending all along
    finally:
        probe.stop(intruder)
        probe.stop(agent)
    assert 666.0 not in marks and set(marks) == {3.0}
    # A subscriber the monitor holds itself sees the agent (the monitor user may subscribe).
    assert seen_by_monitor.get(keys.traj(3))["plan_ms"] == 3.0


def test_an_agent_cannot_publish_or_be_present_as_another(secured, buses) -> None:
    _, sec = secured
    world = Bus(as_user(sec, WORLD_USER), "world")
    buses.append(world)
    got: list[tuple[str, float]] = []
    world.subscribe(None, keys.ALL, lambda key, msg: got.append((key, float(msg.get("plan_ms", -1)))))
    presence = world.watch_presence(keys.ALL_PRESENCE)
    other = Bus(as_user(sec, MONITOR_USER), "another-subscriber")
    buses.append(other)
    got_elsewhere: list[str] = []
    other.subscribe(None, keys.ALL, lambda key, msg: got_elsewhere.append(key))
    settle()
    three = as_user(sec, agent_user(3))
    procs = [
        probe.spawn("spoof", three, "--id", "4", "--hz", "200", "--count", "0", "--mark", "4"),
        probe.spawn("presence", three, "--id", "4"),  # agent 3's credentials, agent 4's token
        probe.spawn("presence", three, "--id", "3"),
        probe.spawn("spoof", three, "--id", "3", "--hz", "50", "--count", "0", "--mark", "3"),
    ]
    try:
        assert wait_until(lambda: sum(k == keys.traj(3) for k, _ in got) >= 50, 20.0)
        assert wait_until(lambda: keys.presence(3) in presence.alive(), 5.0)
        assert "spoof: sent" in probe.stderr_of(procs[0])
    finally:
        for proc in procs:
            probe.stop(proc)
    assert {k for k, _ in got} == {keys.traj(3)} and {m for _, m in got} == {3.0}
    assert keys.traj(4) not in got_elsewhere and keys.traj(3) in got_elsewhere
    assert keys.presence(4) not in presence.alive()
    # Its own token goes when it does (undeclarations pass the ACL too).
    assert wait_until(lambda: keys.presence(3) not in presence.alive(), 5.0)


def test_only_the_launchers_stop_notices_get_through(secured, buses) -> None:
    """swarm/launch/stops (a remote agent's stop, for its host's launcher): the launcher's notices reach a
    subscriber; the world's, a monitor's and an agent's, well-formed and sent alongside, never do."""
    _, sec = secured
    host = Bus(as_user(sec, agent_user(4)), "subscriber")  # any user may subscribe
    buses.append(host)
    stops = host.queue("stop", keys.LAUNCH_STOPS, maxsize=10_000)
    users = (LAUNCHER_USER, WORLD_USER, MONITOR_USER, agent_user(3))
    senders = {user: Bus(as_user(sec, user), user) for user in users}
    buses.extend(senders.values())
    settle()
    for _ in range(20):
        for user, bus in senders.items():
            notice = {"tick": 3, "t": 0.2, "agent": 3, "duration_s": 1.0, "detail": user}
            bus.publish("stop", keys.LAUNCH_STOPS, notice)
        time.sleep(0.01)
    seen: list[str] = []

    def drain() -> list[str]:
        while not stops.empty():
            seen.append(stops.get_nowait()[1]["detail"])
        return seen

    assert wait_until(lambda: drain().count(LAUNCHER_USER) == 20, 10.0), seen
    time.sleep(0.3)
    assert set(drain()) == {LAUNCHER_USER}, seen
