"""The live Foxglove view (launch/foxglove_live.py, launch/viewing/foxglove_live.py): real processes and
real Zenoh on loopback. A secured run's router (comms/security.py credentials) with the server started
on the run's monitor.json5, a stand-in world publishing on the world's credentials, and a WebSocket
client in the test speaking Foxglove's protocol: serverInfo and advertise messages, a subscription to a
drone's scans answered with binary message-data frames carrying the scan's sim time and points, the
static obstacles sent again to a client that subscribes after they were published, the server's
clock; the ACL lets the monitor hold the server's token and nothing more; `swarm.py --foxglove` starts
and stops it with a run. Skips without the optional extra (pip install -e .[foxglove])."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from comms import keys
from comms.bus import Bus
from comms.messages import ObstacleShape
from comms.security import LAUNCHER_USER, MONITOR_USER, WORLD_USER, RunSecurity, access_control
from comms.session import Router, ZenohOptions
from launch.benchmarks.realtime import COMPARISONS
from launch.viewing import foxglove_live as fl
from launch.viewing import foxglove_mcap as fm

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"
FRONT_END = ROOT / "launch" / "foxglove_live.py"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's server speaks the first
MESSAGE_DATA, TIME = 0x01, 0x02  # binary opcodes, server to client
SERVING = re.compile(r"foxglove: serving ws://127\.0\.0\.1:(\d+) ")


@pytest.fixture(scope="module")
def fg():
    return pytest.importorskip("foxglove", reason="the optional 'foxglove' extra: pip install -e .[foxglove]")


@pytest.fixture(scope="module")
def ws_client():
    return pytest.importorskip("websockets.sync.client")


@pytest.fixture
def secured(tmp_path) -> Iterator[RunSecurity]:
    """A run's credentials and its router, as launch/swarm.py makes them (2 agents)."""
    sec = RunSecurity.mint(tmp_path / "run", 2)
    with Router(settings=sec.router_settings()) as router:
        sec.write_client_configs(router.endpoint)
        yield sec


def as_user(sec: RunSecurity, user: str) -> ZenohOptions:
    return ZenohOptions(config_path=str(sec.config_path(user)))


class World:
    """Stands in for the world: per tick (15 Hz of wall time, sim time tick / 15) poses of two drones,
    drone 0's scan and the obstacles (one static sphere, one moving box), on the world's credentials."""

    def __init__(self, sec: RunSecurity) -> None:
        self.bus = Bus(as_user(sec, WORLD_USER), "world")
        self.stop = threading.Event()
        self.points = np.array([[1.0, 0.5, 0.25], [-2.0, 0.0, 1.5], [0.0, 3.0, -0.5]])
        self.thread = threading.Thread(target=self.loop, daemon=True)

    def loop(self) -> None:
        tick = 0
        while not self.stop.is_set():
            t = tick / 15
            self.bus.publish(
                "poses",
                keys.WORLD_POSES,
                {
                    "tick": tick,
                    "t": t,
                    "ids": np.arange(2),
                    "positions": np.array([[t, 0.0, 1.0], [0.0, t, 1.0]]),
                    "velocities": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                    "statuses": ["flying", "flying"],
                },
            )
            self.bus.publish(
                "scan",
                keys.scan(0),
                {
                    "tick": tick,
                    "t": t,
                    "points": self.points,
                    "position": np.array([t, 0.0, 1.0]),
                    "velocity": np.array([1.0, 0.0, 0.0]),
                    "acceleration": np.zeros(3),
                    "quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
                    "goal": np.array([10.0, 0.0, 1.0]),
                },
            )
            motion = np.zeros((2, 7))
            motion[0, 1:4] = [5.0, 5.0, 1.0]
            motion[1] = [1, 0.0, -5.0, 1.0, 2.0, 0.5, 0.0]
            self.bus.publish(
                "obstacles",
                keys.WORLD_OBSTACLES,
                {
                    "tick": tick,
                    "t": t,
                    "shapes": np.array([ObstacleShape.SPHERE, ObstacleShape.BOX]),
                    "centers": np.array([[5.0, 5.0, 1.0], [t, -5.0, 1.0]]),
                    "sizes": np.array([[0.5, 0.0, 0.0], [0.3, 0.3, 0.3]]),
                    "axes": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]),
                    "motion": motion,
                },
            )
            tick += 1
            self.stop.wait(1 / 15)

    def __enter__(self) -> World:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=5.0)
        self.bus.close()


def start_server(sec: RunSecurity, tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "foxglove.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, str(FRONT_END), "--config", str(sec.monitor_config_path)]
            + ["--port", "0", "--radius", "0.15"],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return proc, log


def served_port(log: Path, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = SERVING.search(log.read_text())
        if found:
            return int(found.group(1))
        time.sleep(0.05)
    raise AssertionError(f"the server printed no address: {log.read_text()}")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def receive_until(ws, done, timeout: float = 20.0) -> None:
    """Feed every frame to `done(frame)` until it returns True."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if done(frame):
            return
    raise AssertionError("timed out")


def test_a_client_gets_the_live_run_on_foxglove_channels(fg, ws_client, secured, tmp_path) -> None:
    proc, log = start_server(secured, tmp_path)
    try:
        with Bus(as_user(secured, LAUNCHER_USER), "launcher") as launcher:
            # The monitor's credentials may hold the server's token: the launcher sees it once subscribed.
            assert fl.wait_for_server(launcher, 30.0, running=lambda: proc.poll() is None), log.read_text()
        port = served_port(log)
        with World(secured) as world:
            with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
                assert ws.subprotocol in SUBPROTOCOLS
                info = json.loads(ws.recv(timeout=10))
                assert info["op"] == "serverInfo" and info["name"] == fl.SERVER_NAME
                assert "time" in info["capabilities"]
                channels: dict[str, dict] = {}
                wanted = {fm.scan_topic(0), fm.STATIC_OBSTACLES_TOPIC, fm.TF_TOPIC, fm.METRICS_TOPIC}

                def advertised(frame) -> bool:
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg["op"] == "advertise":
                            channels.update({c["topic"]: c for c in msg["channels"]})
                    return wanted <= set(channels)

                receive_until(ws, advertised)
                assert channels[fm.scan_topic(0)]["schemaName"] == "foxglove.PointCloud"
                assert channels[fm.STATIC_OBSTACLES_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
                assert channels[fm.METRICS_TOPIC]["schemaName"] == "pcswarm.Metrics"
                assert channels[fm.scan_topic(0)]["encoding"] == "protobuf"
                # The static obstacles went out once, before anyone subscribed: a late client gets them.
                subs = {1: fm.scan_topic(0), 2: fm.STATIC_OBSTACLES_TOPIC}
                asked = [{"id": k, "channelId": channels[t]["id"]} for k, t in subs.items()]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": asked}))
                got: dict[int, list[tuple[int, bytes]]] = {1: [], 2: []}
                clock: list[int] = []

                def data(frame) -> bool:
                    if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                        sub, log_time = struct.unpack_from("<IQ", frame, 1)
                        got[sub].append((log_time, frame[13:]))
                    elif isinstance(frame, bytes) and frame[0] == TIME:
                        clock.append(struct.unpack_from("<Q", frame, 1)[0])
                    return len(got[1]) >= 3 and len(got[2]) >= 1 and bool(clock)

                receive_until(ws, data)
            world.stop.set()
        # Scans: log times on the sim clock (tick / 15 s, as in a converted file), the points' bytes.
        xyz = world.points.astype("<f4").tobytes()
        for log_time, payload in got[1]:
            tick = round(log_time * 15 / 1e9)
            assert log_time == fm.ns_of(tick / 15)
            assert xyz in payload
        times = [t for t, _ in got[1]]
        assert times == sorted(times)
        assert max(clock) >= min(times) and max(clock) < 3600 * 10**9  # the run's clock, not the wall's
        assert b"obstacle:0" in got[2][0][1] and b"obstacle:1" not in got[2][0][1]  # the static one only
    finally:
        stop(proc)
    out = log.read_text()
    assert proc.returncode == 0, out
    summary = out.strip().splitlines()[-1]
    assert summary.startswith("foxglove: received [") and "scan" in summary and "poses" in summary, out


def test_the_server_stops_when_its_launcher_is_gone(fg, secured, tmp_path) -> None:
    # --parent names the launcher that started it; a server whose parent is another process stops.
    log = tmp_path / "foxglove.log"
    with open(log, "wb") as out:
        argv = [sys.executable, str(FRONT_END), "--config", str(secured.monitor_config_path), "--port", "0"]
        proc = subprocess.Popen(argv + ["--parent", "1"], stdout=out, stderr=subprocess.STDOUT)
    try:
        assert proc.wait(timeout=60) == 0, log.read_text()
    finally:
        stop(proc)
    assert "the launcher that started this server is gone" in log.read_text()


def test_the_acl_gives_the_monitor_the_servers_token_and_nothing_else() -> None:
    acl = access_control(3, {"b": [2]})
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p["rules"] for p in acl["policies"]}
    assert "foxglove-presence" in policies[MONITOR_USER]
    assert rules["foxglove-presence"]["messages"] == ["liveliness_token"]
    assert rules["foxglove-presence"]["key_exprs"] == [keys.FOXGLOVE_PRESENCE]
    token = zenoh.KeyExpr(keys.FOXGLOVE_PRESENCE)
    for user, rids in policies.items():
        own = [rules[r] for r in rids if r not in ("receive", "subscribe")]
        reaches = [r["id"] for r in own if any(zenoh.KeyExpr(k).intersects(token) for k in r["key_exprs"])]
        assert reaches == (["foxglove-presence"] if user == MONITOR_USER else []), user
    assert not keys.is_agent_key(keys.FOXGLOVE_PRESENCE) and keys.agent_ids([keys.FOXGLOVE_PRESENCE]) == set()


def test_swarm_foxglove_starts_the_server_before_the_world_and_stops_it(fg, tmp_path) -> None:
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", "--no-record", "--planner", "direct"]
        + ["--n", "2", "--sim-time", "--timeout", "2", "--foxglove", "0"],
        capture_output=True,
        text=True,
        timeout=180,
        start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "Foxglove live view: ws://localhost:" in proc.stdout, proc.stdout
    (run_dir,) = out.iterdir()
    log = (run_dir / "logs" / fl.LOG_NAME).read_text()
    assert SERVING.search(log), log
    # Subscribed before tick 0 and stopped at the end: it saw the whole run, the result included.
    summary = log.strip().splitlines()[-1]
    assert re.search(r"received \[.*result 1", summary) and "scan" in summary, log
    result = json.loads((run_dir / "result.json").read_text())
    assert len(result["agents"]) == 2


def test_without_the_extra_the_front_end_names_it(monkeypatch, capsys) -> None:
    from launch import foxglove_live

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove now raises ImportError
    assert foxglove_live.main(["--connect", "tcp/127.0.0.1:9", "--duration", "1"]) == 2
    assert "pip install -e .[foxglove]" in capsys.readouterr().err


def test_the_realtime_benchmark_compares_the_server() -> None:
    without, with_option = COMPARISONS["foxglove"]
    assert "--foxglove" not in without and "--foxglove" in with_option
