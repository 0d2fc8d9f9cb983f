"""Recorded runs end to end: `swarm.py --record` (real router, world and agents), `replay.py` with a
monitor attached, and `plot.py` on the recording."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from comms import keys
from comms.bus import Bus
from comms.recording import read_recording
from comms.session import ZenohOptions

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"
REPLAY = ROOT / "launch" / "replay.py"
PLOT = ROOT / "launch" / "plot.py"
MONITOR = ROOT / "launch" / "monitor.py"


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory) -> Path:
    """Two drones head-on (scenarios/collide.yaml), one killed half a second in; about 4 s."""
    out = tmp_path_factory.mktemp("runs")
    proc = subprocess.run(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", "--record", "--planner", "direct"]
        + ["--sim-time", "--scenario", str(ROOT / "scenarios" / "collide.yaml"), "--kill", "1@0.5"],
        capture_output=True,
        text=True,
        timeout=120,
        start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    (run,) = out.iterdir()
    return run


def test_recording_holds_every_message_the_result_file_counts(recorded_run):
    result = json.loads((recorded_run / "result.json").read_text())
    rec = read_recording(recorded_run / "run.mcap")
    assert rec.complete
    by_class = rec.counts_by_class()
    m = result["measurements"]
    assert by_class["scan"] == m["messages"]["scans_published"]
    world_other = sum(by_class.get(k, 0) for k in ("clock", "poses", "event", "obstacles"))
    assert world_other == m["messages"]["world"]["sent"] - m["messages"]["scans_published"]
    assert by_class["result"] == 1  # published after the world's counters were read
    for agent, stats in m["agents"].items():
        sent = sum(
            1 for msg in rec.messages if msg.key.startswith(f"swarm/{agent}/") and msg.kind != "presence"
        )
        assert (
            sent - sum(1 for msg in rec.messages if msg.key == keys.scan(int(agent)))
            == stats["messages"]["sent"]
        )
    compared = rec.against_result(result)  # the same figures, as the benchmark reports them
    assert len(compared) == 2 + len(m["agents"]) and all(a == b for a, b in compared.values()), compared
    assert by_class["kill"] == 1  # the launcher's notice before it killed agent 1
    killed = [msg for _, msg in rec.of_kind("event", keys.WORLD_EVENTS) if msg["kind"] == "killed"]
    assert [e["agent"] for e in killed] == [1]
    presence = [(r.key, msg["alive"]) for r, msg in rec.of_kind("presence")]
    assert (keys.presence(1), True) in presence and (keys.presence(1), False) in presence
    assert m["recording"]["by_class"] == by_class and m["recording"]["file"] == "run.mcap"
    assert rec.run_info()["radius"] == 0.15 and rec.run_info()["kills"] == [{"agent": 1, "at_s": 0.5}]
    # What the viewer needs to draw it, named by the recording itself.
    assert rec.run_info()["sensing_range"] == 4.0 and rec.run_info()["scenario_file"].endswith(".yaml")


def start_replay(recording: Path, *args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, str(REPLAY), str(recording), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    first = proc.stdout.readline()
    assert "router at tcp/" in first, first + proc.stdout.read()
    return proc, first.split("router at ")[1].split()[0]


def test_replay_sends_the_recorded_tick_sequence_to_a_subscriber(recorded_run):
    recorded = [msg["tick"] for _, msg in read_recording(recorded_run / "run.mcap").of_kind("clock")]
    proc, endpoint = start_replay(recorded_run / "run.mcap", "--speed", "4")
    try:
        ticks: list[int] = []
        done = threading.Event()
        with Bus(ZenohOptions(connect=[endpoint]), "test-monitor") as bus:
            bus.subscribe("clock", keys.WORLD_CLOCK, lambda key, msg: ticks.append(msg["tick"]))
            bus.subscribe("result", keys.WORLD_RESULT, lambda key, msg: done.set())
            assert done.wait(30), proc.stdout.read() if proc.poll() is not None else "no result replayed"
        assert proc.wait(15) == 0
    finally:
        proc.kill()
        proc.wait()
    assert ticks == recorded and ticks == list(range(len(ticks))) and len(ticks) > 5


def test_monitor_attaches_to_a_replay_as_to_a_live_run(recorded_run):
    proc, endpoint = start_replay(recorded_run / "run.mcap", "--pace", "sim")  # ~1.6 s of sim time
    try:
        mon = subprocess.run(
            [sys.executable, str(MONITOR), "--connect", endpoint, "--once", "5"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert mon.returncode == 0, mon.stderr
        last = max(msg["tick"] for _, msg in read_recording(recorded_run / "run.mcap").of_kind("clock"))
        assert f"tick {last} " in mon.stdout, mon.stdout
        assert "agent 1: killed" in mon.stdout, mon.stdout  # the replayed event
        out, _ = proc.communicate(timeout=15)
        assert proc.returncode == 0, out
    finally:
        proc.kill()
        proc.wait()


def test_plot_writes_the_pngs_of_a_run_with_a_kill(recorded_run, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(PLOT), str(recorded_run), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    for name in ("trajectories.png", "distances.png"):
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_plot_distances_agree_with_the_result_file(recorded_run):
    from launch.plot import distances, load_run

    data = load_run(recorded_run)
    d_obs, d_agent = distances(data)
    result = json.loads((recorded_run / "result.json").read_text())
    flying = data.statuses == "flying"
    for i, agent in enumerate(result["agents"]):
        # The world measures a drone while it flies, every physics step; the plot every tick.
        closest = np.nanmin(np.where(flying[:, i], d_agent[:, i], np.nan))
        assert closest >= agent["min_distance_agents_m"] - 1e-9
    (contact,) = data.collisions  # drawn from the result file at its own time and distance
    assert contact["with"] == "agent:1" and contact["distance"] < 2 * data.radius
    assert np.isnan(d_obs).all()  # collide.yaml has no obstacles
    assert data.radius == 0.15 and [e["kind"] for e in data.events if e["kind"] == "killed"]


def test_bad_input_names_what_is_wrong(tmp_path):
    replay = subprocess.run(
        [sys.executable, str(REPLAY), str(tmp_path / "gone.mcap"), "--wait-for-subscriber", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert replay.returncode == 2 and "gone.mcap: no such recording" in replay.stderr
    plot = subprocess.run(
        [sys.executable, str(PLOT), str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert plot.returncode == 2 and "holds no run.mcap" in plot.stderr and "--no-record" in plot.stderr


def test_injected_faults_become_shaded_spans_until_their_end():
    from launch.plot import fault_spans

    faults = [
        {"kind": "stop", "t": 1.0, "agent": 2, "detail": "--stop 2@1:3"},
        {"kind": "partition", "t": 2.0, "agent": None, "detail": "--partition 0-1/2-3@2:1"},
        {"kind": "kill", "t": 2.5, "agent": 1, "detail": "--kill 1@2.5"},  # a world event already
        {"kind": "heal", "t": 3.0, "agent": None, "detail": "--partition 0-1/2-3@2:1"},
        {"kind": "cont", "t": 4.0, "agent": 2, "detail": "--stop: SIGCONT"},
        {"kind": "stop", "t": 5.0, "agent": 3, "detail": "--stop 3@5:9"},  # the run ended first
        {"kind": "kill_world", "t": 6.0, "agent": None, "detail": "--kill-world 6"},
    ]
    spans = [(s["from"], s["to"], s["label"]) for s in fault_spans(faults, t_end=7.0)]
    assert spans == [
        (1.0, 4.0, "stop 2"),
        (2.0, 3.0, "--partition 0-1/2-3@2:1"),
        (5.0, 7.0, "stop 3"),
        (6.0, 7.0, "world killed"),
    ]
