"""Swarms across hosts (launch/host.py, swarm.py --remote-agents): two "hosts" on loopback, each with its
own router (the launcher's and the host launcher's), joined router to router."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from comms import keys
from comms.bus import Bus
from comms.security import (
    LAUNCHER_USER,
    WORLD_USER,
    HostCredentials,
    HostSecurity,
    RunSecurity,
    access_control,
    agent_user,
    host_user,
)
from comms.session import Router, ZenohOptions
from launch.run.remote import RemoteSpec, remote_hosts
from tests.launch.test_swarm import planner_args, processes_mentioning

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"
HOST = ROOT / "launch" / "host.py"

# Eight lanes 2 m apart, alternately +x and -x: the direct planner reaches every goal (about 3.3 s).
LANES = """\
version: 1
name: lanes-8
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 20
world: {generator: none}
agents:
  placement: explicit
  explicit:
""" + "".join(
    f"    - {{start: [{-4.0 * s}, {y}, 2.0], goal: [{4.0 * s}, {y}, 2.0]}}\n"
    for s, y in zip([1, -1] * 4, range(-7, 9, 2), strict=True)
)


@pytest.fixture
def lanes(tmp_path: Path) -> Path:
    path = tmp_path / "lanes.yaml"
    path.write_text(LANES)
    return path


class Proc:
    """A launcher in its own session, its output collected line by line by a thread."""

    def __init__(self, argv: list[str]) -> None:
        self.popen = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for_line(self, needle: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [line for line in self.lines if needle in line]
            if found:
                return found[0]
            if self.popen.poll() is not None:
                self._reader.join(timeout=2)
                break
            time.sleep(0.02)
        raise AssertionError(f"no line with {needle!r} within {timeout} s:\n{self.output()}")

    def wait(self, timeout: float) -> int:
        code = self.popen.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return code

    def stop(self) -> None:
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGCONT)
            os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.stop()


def start_swarm(procs: list[Proc], out: Path, *args: str) -> Proc:
    p = Proc([sys.executable, str(SWARM), "--out", str(out), "--quiet", *planner_args(args)])
    procs.append(p)
    return p


def start_host_for(procs: list[Proc], swarm: Proc, out: Path, name: str, *args: str) -> Proc:
    """launch/host.py with the command line the launcher printed for host `name`."""
    line = swarm.wait_for_line(f"remote host {name!r}", timeout=60)
    words = line.split()
    endpoint = words[words.index("--connect") + 1]
    agents = words[words.index("--agents") + 1]
    host_file = Path(words[words.index("copy") + 1])
    p = Proc(
        [
            sys.executable,
            str(HOST),
            "--connect",
            endpoint,
            "--agents",
            agents,
            "--credentials",
            str(host_file),
        ]
        + ["--out", str(out), "--quiet", *args]
    )
    procs.append(p)
    return p


def result_of(out: Path) -> dict:
    results = sorted(out.glob("*/result.json"))
    assert results, f"no result.json under {out}"
    return json.loads(results[-1].read_text())


def host_result_of(out: Path) -> dict:
    results = sorted(out.glob("*/host_result.json"))
    assert results, f"no host_result.json under {out}"
    return json.loads(results[-1].read_text())


def comparable(result: dict) -> dict:
    """The result outside measurements and processes, and without the host fields."""
    out = {k: v for k, v in result.items() if k not in ("measurements", "processes", "hosts")}
    out["agents"] = [{k: v for k, v in a.items() if k != "host"} for a in result["agents"]]
    return out


SIM = ("--planner", "direct", "--sim-time")


# --- two hosts, end to end ------------------------------------------------------------------------


def test_two_routers_fly_the_same_run_as_one(tmp_path: Path, lanes: Path, procs: list[Proc]) -> None:
    swarm = start_swarm(procs, tmp_path / "two", "--scenario", str(lanes), *SIM, "--remote-agents", "b=4-7")
    host = start_host_for(procs, swarm, tmp_path / "host-b", "b")
    assert swarm.wait(timeout=180) == 0, swarm.output()
    assert host.wait(timeout=30) == 0, host.output()
    two = result_of(tmp_path / "two")

    single = start_swarm(procs, tmp_path / "one", "--scenario", str(lanes), *SIM)
    assert single.wait(timeout=180) == 0, single.output()
    one = result_of(tmp_path / "one")

    assert two["success"] and two["n_agents"] == 8
    assert json.dumps(comparable(two), sort_keys=True) == json.dumps(comparable(one), sort_keys=True)
    assert [a["host"] for a in two["agents"]] == ["local"] * 4 + ["b"] * 4
    assert two["hosts"]["b"]["agents"] == [4, 5, 6, 7] and two["hosts"]["local"]["agents"] == [0, 1, 2, 3]
    assert [a["host"] for a in one["agents"]] == ["local"] * 8
    # The remote agents were the host's processes, not the launcher's.
    assert not any(name.startswith(("agent-4", "agent-5", "agent-6", "agent-7")) for name in two["processes"])
    here = host_result_of(tmp_path / "host-b")
    assert here["ending"] == "run_ended" and here["secured"]
    assert {f"agent-{k}" for k in range(4, 8)} <= set(here["processes"])
    assert all(here["processes"][f"agent-{k}"]["exit_code"] == 0 for k in range(4, 8))
    assert sorted(here["agents_stats"]) == ["4", "5", "6", "7"]


def test_remote_agent_killed_through_its_host_is_recorded_killed(
    tmp_path: Path, lanes: Path, procs: list[Proc]
) -> None:
    swarm = start_swarm(
        procs, tmp_path / "run", "--scenario", str(lanes), *SIM, "--remote-agents", "b=4-7", "--kill", "6@1.0"
    )
    host = start_host_for(procs, swarm, tmp_path / "host-b", "b")
    assert swarm.wait(timeout=180) == 0, swarm.output()
    assert host.wait(timeout=30) == 0, host.output()
    result = result_of(tmp_path / "run")
    killed = result["agents"][6]
    assert killed["status"] == "killed" and killed["killed"]["reason"] == "killed", killed
    assert 1.0 <= killed["killed"]["t"] < 2.0
    assert all(a["reached"] for a in result["agents"] if a["id"] != 6), "the others carry on"
    (fault,) = result["faults"]
    assert fault["kind"] == "kill" and fault["agent"] == 6 and fault["host"] == "b"
    here = host_result_of(tmp_path / "host-b")
    assert [k["agent"] for k in here["kills"]] == [6]
    assert here["processes"]["agent-6"] == {
        "pid": here["processes"]["agent-6"]["pid"],
        "exit_code": -signal.SIGKILL,
        "killed_on_purpose": True,
    }


@pytest.mark.slow
def test_remote_agent_stopped_through_its_host_is_resumed_and_listed(
    tmp_path: Path, lanes: Path, procs: list[Proc]
) -> None:
    """--stop of a remote agent: the launcher's notice (swarm/launch/stops) reaches its host, whose
    launcher SIGSTOPs it and SIGCONTs it 2 wall seconds later; both results say so."""
    # 40 ms on scans and trajectories: each lockstep tick then takes at least 80 ms of wall time, so the
    # run outlasts the stop whatever the machine's speed (about 3 s of wall time after the SIGCONT: the
    # world waits a lease for the hung agent, then flies the other 2.3 s of sim time).
    swarm = start_swarm(
        procs, tmp_path / "run", "--scenario", str(lanes), *SIM, "--remote-agents", "b=4-7",
        "--stop", "5@1.0:2", "--delay-ms", "40", "--fault-keys", "scan,traj",
    )  # fmt: skip
    host = start_host_for(procs, swarm, tmp_path / "host-b", "b")
    assert swarm.wait(timeout=120) == 0, swarm.output()
    assert host.wait(timeout=30) == 0, host.output()
    result = result_of(tmp_path / "run")
    stop, cont = result["faults"]
    assert (stop["kind"], stop["agent"], stop["host"], stop["duration_s"]) == ("stop", 5, "b", 2.0), stop
    assert stop["detail"] == "--stop: SIGSTOP for 2 s by host b" and stop["origin"] == "flag"
    assert 1.0 <= stop["t"] < 1.5
    assert (cont["kind"], cont["agent"], cont["host"]) == ("cont", 5, "b")
    assert cont["detail"] == "--stop: SIGCONT by host b"  # when due, not "(the run ended first)"
    assert 2.0 <= cont["wall"] - stop["wall"] < 3.0
    # Hung past the lease: the run's world lost it (its host router dropped its session) and flew on.
    assert result["agents"][5]["status"] == "lost", result["agents"][5]
    assert all(a["reached"] for a in result["agents"] if a["id"] != 5), "the others carry on"
    line = [(e["source"], e["kind"], e["agent"]) for e in result["timeline"]]
    assert line.index(("faults", "stop", 5)) < line.index(("world", "lost", 5))
    assert ("faults", "cont", 5) in line
    # The host carried it out: SIGSTOP as the notice came, SIGCONT after its 2 s, before the run ended.
    here = host_result_of(tmp_path / "host-b")
    (done,) = here["stops"]
    assert (done["agent"], done["duration_s"], done["t"], done["tick"]) == (5, 2.0, stop["t"], stop["tick"])
    assert done["detail"] == "launch/swarm.py --stop" and done["resumed"] == "due", done
    assert 0.0 <= done["wall"] - stop["wall"] < 1.0  # one machine's clock: the notice's latency
    assert 2.0 <= done["resumed_wall"] - done["wall"] < 3.0
    assert here["kills"] == [] and here["ending"] == "run_ended"
    # Nothing crashed, the stopped agent included (after SIGCONT it found its session gone and exited).
    codes = {name: p["exit_code"] for name, p in here["processes"].items()}
    assert codes == dict.fromkeys(codes, 0) and {f"agent-{k}" for k in range(4, 8)} <= set(codes), codes
    local = {name: p["exit_code"] for name, p in result["processes"].items()}
    assert local == dict.fromkeys(local, 0), local
    assert not processes_mentioning(str(tmp_path))


class Relay:
    """A TCP relay on loopback between the host's router and the run's: `freeze()` stops forwarding
    without closing anything (a link that goes silent, as a cable pulled), and refuses new connections."""

    def __init__(self, target: str) -> None:
        host, port = target.removeprefix("tcp/").rsplit(":", 1)
        self.target = (host, int(port))
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp/127.0.0.1:{self.listener.getsockname()[1]}"
        self.frozen = threading.Event()
        self.sockets: list[socket.socket] = [self.listener]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            if self.frozen.is_set():
                conn.close()
                continue
            upstream = socket.create_connection(self.target)
            self.sockets += [conn, upstream]
            for a, b in ((conn, upstream), (upstream, conn)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        while not self.frozen.is_set():
            try:
                data = src.recv(65536)
                if not data or self.frozen.is_set():
                    break
                dst.sendall(data)
            except OSError:
                break
        self.frozen.wait()  # hold both sockets open: silence, not a close

    def freeze(self) -> None:
        self.frozen.set()
        self.listener.close()

    def close(self) -> None:
        self.frozen.set()
        for sock in self.sockets:
            sock.close()


def test_lost_link_between_routers_shows_as_lost_agents(
    tmp_path: Path, lanes: Path, procs: list[Proc]
) -> None:
    """The link between the two routers goes silent mid-run (both routers alive): the run goes on without
    the host's agents, recorded as lost, instead of waiting for them; the host launcher says the link
    was lost, and its agents exit by themselves."""
    swarm = start_swarm(
        procs, tmp_path / "run", "--scenario", str(lanes), *SIM, "--remote-agents", "b=4-7", "--kill", "0@1.5"
    )
    line = swarm.wait_for_line("remote host 'b'", timeout=60)
    words = line.split()
    relay = Relay(words[words.index("--connect") + 1])
    try:
        host = Proc(
            [sys.executable, str(HOST), "--connect", relay.endpoint, "--agents", "4-7"]
            + ["--credentials", words[words.index("copy") + 1], "--out", str(tmp_path / "host-b"), "--quiet"]
        )
        procs.append(host)
        # The launcher's own kill at sim 1.5 s tells us the run is under way; then the link goes silent.
        swarm.wait_for_line("fault kill agent 0", timeout=120)
        relay.freeze()
        frozen_at = time.monotonic()
        assert swarm.wait(timeout=60) == 0, swarm.output()
        took = time.monotonic() - frozen_at
        assert host.wait(timeout=30) == 1, host.output()
    finally:
        relay.close()
    result = result_of(tmp_path / "run")
    assert [a["status"] for a in result["agents"][4:]] == ["lost"] * 4, result["agents"]
    assert all(a["killed"]["t"] >= 1.5 for a in result["agents"][4:])
    assert all(a["reached"] for a in result["agents"][1:4])
    # About one lease (1 s), then the local agents fly on: not the world's 10 s deadline per tick.
    assert took < 20, f"the run took {took:.1f} s after the link went silent"
    assert "the link to the run's router is lost" in host.output()
    here = host_result_of(tmp_path / "host-b")
    assert here["ending"] == "link_lost"
    assert all(here["processes"][f"agent-{k}"]["exit_code"] == 0 for k in range(4, 8)), here["processes"]


def test_missing_remote_host_ends_the_run_with_a_clear_error(
    tmp_path: Path, lanes: Path, procs: list[Proc]
) -> None:
    swarm = start_swarm(
        procs,
        tmp_path / "run",
        "--scenario",
        str(lanes),
        *SIM,
        "--remote-agents",
        "b=4-7",
        "--remote-timeout",
        "2",
    )
    assert swarm.wait(timeout=120) == 1, swarm.output()
    out = swarm.output()
    assert "remote host 'b': agents 4-7 not present after 2 s" in out, out
    assert "launch/host.py --connect" in out and "--agents 4-7 --credentials b.json" in out


# --- credentials and the ACL across routers -------------------------------------------------------


def test_host_file_holds_only_what_its_agents_need(tmp_path: Path) -> None:
    sec = RunSecurity.mint(tmp_path / "run", 8, {"b": [4, 5, 6, 7]})
    creds = sec.host_credentials("b", "tcp/127.0.0.1:7447", "abc123", {"planner": "direct"})
    path = creds.write(tmp_path / "run" / "hosts" / "b.json")
    assert path.stat().st_mode & 0o777 == 0o600
    text = path.read_text()
    for k in range(4, 8):
        assert sec.passwords[agent_user(k)] in text
    assert sec.passwords[host_user("b")] in text
    others = [u for u in sec.passwords if u not in {host_user("b"), *(agent_user(k) for k in range(4, 8))}]
    assert others and not any(sec.passwords[u] in text for u in others), "no other process's password"
    # The run's router admits the host's router, not the remote agents themselves.
    users = [line.split(":")[0] for line in sec.dictionary_path.read_text().splitlines()]
    assert host_user("b") in users and not {agent_user(k) for k in range(4, 8)} & set(users)
    assert HostCredentials.load(path).agent_passwords == creds.agent_passwords


def test_host_acl_grants_exactly_its_agents_keys() -> None:
    acl = access_control(4, {"b": [2, 3]})
    (policy,) = [p for p in acl["policies"] if p["id"] == host_user("b")]
    assert policy["rules"] == [
        "receive",
        "subscribe",
        "agent-2-publishes",
        "agent-2-presence",
        "agent-3-publishes",
        "agent-3-presence",
    ]
    with pytest.raises(ValueError, match="agent 2 is given to two hosts"):
        access_control(4, {"b": [2], "c": [2]})
    with pytest.raises(ValueError, match="names agent 4"):
        access_control(4, {"b": [4]})


def test_remote_agents_flag_parses_and_refuses_clashes() -> None:
    specs = [RemoteSpec.parse("gpu1=8-11"), RemoteSpec.parse("12,13-15")]
    assert remote_hosts(specs, 16) == {"gpu1": (8, 9, 10, 11), "remote-2": (12, 13, 14, 15)}
    with pytest.raises(ValueError, match="to two hosts"):
        remote_hosts([RemoteSpec.parse("a=1-3"), RemoteSpec.parse("b=3")], 8)
    with pytest.raises(ValueError, match="only agents 0..7"):
        remote_hosts([RemoteSpec.parse("8")], 8)


def test_host_refuses_agents_its_file_is_not_for(tmp_path: Path) -> None:
    sec = RunSecurity.mint(tmp_path / "run", 8, {"b": [4, 5, 6, 7]})
    path = sec.host_credentials("b", "tcp/127.0.0.1:1", "abc", {"planner": "direct"}).write(
        tmp_path / "b.json"
    )
    proc = subprocess.run(
        [sys.executable, str(HOST), "--agents", "0-3", "--credentials", str(path), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--agents 0-3 but the host file" in proc.stderr and "agents 4-7" in proc.stderr


def wait_until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_only_the_run_launchers_stop_notices_reach_a_host(tmp_path: Path) -> None:
    """swarm/launch/stops across the two routers: the run's launcher's notices reach the host's launcher
    (subscribed at its own router); the host's agent, the host's launcher and the run's world cannot
    send one, to the host or to anyone at the run's router."""
    run = RunSecurity.mint(tmp_path / "run", 8, {"b": [4]})
    with Router(settings=run.router_settings()) as upstream:
        run.write_client_configs(upstream.endpoint)
        creds = run.host_credentials("b", upstream.endpoint, upstream.zid, {})
        host = HostSecurity.setup(tmp_path / "host", creds)
        buses: list[Bus] = []
        try:
            with Router(settings=host.router_settings(), connect=[upstream.endpoint]) as mine:
                host.write_client_configs(mine.endpoint)

                def at(sec: RunSecurity | HostSecurity, user: str, name: str) -> Bus:
                    buses.append(Bus(ZenohOptions(config_path=str(sec.config_path(user))), name))
                    return buses[-1]

                host_launcher = at(host, LAUNCHER_USER, "host-b")
                at_host = host_launcher.queue("stop", keys.LAUNCH_STOPS, maxsize=10_000)
                watcher = at(run, agent_user(0), "agent-0")  # anyone at the run's router may subscribe
                at_run = watcher.queue("stop", keys.LAUNCH_STOPS, maxsize=10_000)
                agent = at(host, agent_user(4), "agent-4")
                senders = {
                    "launcher": at(run, LAUNCHER_USER, "launcher"),
                    "world": at(run, WORLD_USER, "world"),
                    "host agent": agent,
                    # Another Zenoh session with the host launcher's credentials (a session's own
                    # subscribers would see its own denied puts: the ACL acts in the routers).
                    "host launcher": at(host, LAUNCHER_USER, "host-b-spoofer"),
                }
                watcher.watch_presence(keys.ALL_PRESENCE)
                agent.declare_presence(keys.presence(4))  # seen at the run's router: the routers are linked
                assert wait_until(lambda: keys.presence(4) in watcher.alive(), 10), watcher.alive()
                time.sleep(0.3)  # the subscriptions reach both routers
                seen: dict[str, list[str]] = {"host": [], "run": []}

                def drain() -> dict[str, list[str]]:
                    for where, q in (("host", at_host), ("run", at_run)):
                        while not q.empty():
                            seen[where].append(q.get_nowait()[1]["detail"])
                    return seen

                for _ in range(20):
                    for who, bus in senders.items():
                        msg = {"tick": 3, "t": 0.2, "agent": 4, "duration_s": 1.0, "detail": who}
                        bus.publish("stop", keys.LAUNCH_STOPS, msg)
                    time.sleep(0.02)
                assert wait_until(lambda: drain()["host"].count("launcher") == 20, 10), seen
                assert wait_until(lambda: drain()["run"].count("launcher") == 20, 5), seen
                time.sleep(0.3)
                drain()
                assert set(seen["host"]) == {"launcher"} and set(seen["run"]) == {"launcher"}, seen
        finally:
            for bus in buses:
                bus.close()


def test_host_router_speaks_only_for_its_agents_at_the_run_router(tmp_path: Path) -> None:
    """A host router that admits more than it was given (here agent 1, which it claims falsely) still
    gets only its own agents' keys through the run's router: that router checks the host as a whole.
    And a host router with a wrong password does not join at all."""
    run = RunSecurity.mint(tmp_path / "run", 8, {"b": [4]})
    with Router(settings=run.router_settings()) as upstream:
        run.write_client_configs(upstream.endpoint)
        good = run.host_credentials("b", upstream.endpoint, upstream.zid, {})
        forged = HostCredentials(
            "b",
            (1, 4),
            upstream.endpoint,
            upstream.zid,
            good.router_password,
            {1: "made-up", 4: good.agent_passwords[4]},
            {},
        )
        host = HostSecurity.setup(tmp_path / "host", forged)
        world = Bus(ZenohOptions(config_path=str(run.config_path("world"))), "world")
        try:
            with Router(settings=host.router_settings(), connect=[upstream.endpoint]) as mine:
                host.write_client_configs(mine.endpoint)
                seen: list[str] = []
                world.subscribe(None, keys.ALL_TRAJS, lambda key, msg: seen.append(key))
                world.watch_presence(keys.ALL_PRESENCE)
                agents = {
                    k: Bus(ZenohOptions(config_path=str(host.config_path(agent_user(k)))), f"agent-{k}")
                    for k in (1, 4)
                }
                try:
                    for k, bus in agents.items():
                        bus.declare_presence(keys.presence(k))
                    traj = {"t0": 0.0, "duration": 1.0, "status": "ok", "plan_ms": 0.1}
                    traj["control_points"] = np.zeros((10, 3))
                    assert wait_until(lambda: keys.presence(4) in world.alive(), 10), world.alive()
                    for tick in range(20):
                        for k, bus in agents.items():
                            bus.publish("traj", keys.traj(k), {**traj, "tick": tick})
                        time.sleep(0.02)
                    assert wait_until(lambda: keys.traj(4) in seen, 5)
                    time.sleep(0.3)
                    assert keys.traj(1) not in seen and keys.presence(1) not in world.alive()
                finally:
                    for bus in agents.values():
                        bus.close()
        finally:
            world.close()
        wrong = HostCredentials("b", (4,), upstream.endpoint, upstream.zid, "wrong", good.agent_passwords, {})
        bad = HostSecurity.setup(tmp_path / "bad", wrong)
        with pytest.raises(ConnectionError, match="as user 'host-b'"):
            Router(settings=bad.router_settings(), connect=[upstream.endpoint], connect_timeout_s=2.0)
