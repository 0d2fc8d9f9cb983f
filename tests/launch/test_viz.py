"""The 3D view (launch/viz.py, launch/replay.py --viz): the message -> drawable conversions (numpy only,
always run), the error without the optional extra, and, where rerun-sdk is installed, a recording and a
live Bus feed turned into an .rrd whose entities are read back."""

from __future__ import annotations

import importlib.util
import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from comms import codec, keys
from comms.messages import MotionKind, ObstacleShape
from comms.recording import RecordingWriter
from comms.trajectory import BSpline
from launch import replay
from launch.viewing import geometry, live, rerun_stream, scene, swarm_viz

ROOT = Path(__file__).resolve().parents[2]
HAVE_RERUN = importlib.util.find_spec("rerun") is not None
needs_rerun = pytest.mark.skipif(
    not HAVE_RERUN, reason="rerun-sdk (the optional 'viz' extra: pip install -e .[viz]) is not installed"
)

# --- a small synthetic run: 3 drones, 4 ticks ---------------------------------------------------------

TICKS = 4
STARTS = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [20.0, 0.0, 1.0]])  # 0-1: 2 m apart; 2: far off


def statuses(tick: int) -> list[str]:
    return ["flying", "reached" if tick >= 3 else "flying", "flying"]


def poses(tick: int) -> dict:
    return {
        "tick": tick,
        "t": tick / 15,
        "ids": np.arange(3),
        "positions": STARTS + [0.1 * tick, 0.0, 0.0],
        "velocities": np.zeros((3, 3)),
        "statuses": statuses(tick),
    }


def scan(agent: int, tick: int, m: int = 50) -> dict:
    points = np.random.default_rng(tick).normal(size=(m, 3)).astype(np.float32)
    return {
        "tick": tick,
        "t": tick / 15,
        "points": points,
        "position": STARTS[agent] + [0.1 * tick, 0.0, 0.0],
        "velocity": np.zeros(3),
        "acceleration": np.zeros(3),
        "quaternion": [1.0, 0.0, 0.0, 0.0],
        "goal": STARTS[agent] + [5.0, 0.0, 0.0],
    }


def traj(agent: int, tick: int) -> dict:
    cp = STARTS[agent] + np.linspace(0.0, 1.0, 10)[:, None] * [1.0, 0.5, 0.0]
    return {
        "tick": tick,
        "t0": tick / 15,
        "duration": 1.0,
        "control_points": cp,
        "status": "ok" if agent else "fallback",
        "plan_ms": 1.0,
    }


def obstacles(tick: int) -> dict:
    motion = np.zeros((3, 7))
    motion[1, 0] = MotionKind.TREFOIL
    return {
        "tick": tick,
        "t": tick / 15,
        "shapes": np.array([ObstacleShape.CYLINDER, ObstacleShape.SPHERE, ObstacleShape.BOX]),
        "centers": np.array([[1.0, 3.0, 0.0], [0.0, -3.0, 1.0 + 0.1 * tick], [5.0, 5.0, 1.0]]),
        "sizes": np.array([[0.3, 5.0, 0.0], [0.4, 0.0, 0.0], [0.5, 0.5, 0.5]]),
        "axes": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]),
        "motion": motion,
    }


def event(tick: int, kind: str, agent: int, partner: str = "") -> dict:
    return {"tick": tick, "t": tick / 15, "kind": kind, "agent": agent, "partner": partner, "detail": ""}


def run_messages() -> list[tuple[str, str, dict]]:
    """(kind, key, message) in the order a world tick sends them."""
    out = []
    for tick in range(TICKS):
        out.append(("obstacles", keys.WORLD_OBSTACLES, obstacles(tick)))
        for agent in range(3):
            if statuses(tick)[agent] == "flying":
                out.append(("scan", keys.scan(agent), scan(agent, tick)))
                out.append(("traj", keys.traj(agent), traj(agent, tick)))
        if tick == 3:
            out.append(("event", keys.WORLD_EVENTS, event(tick, "reached", 1)))
        out.append(("poses", keys.WORLD_POSES, poses(tick)))
    out.append(("event", keys.LAUNCH_KILLS, event(-1, "killed", 2)))
    result = {
        "success": False,
        "t_end": TICKS / 15,
        "ticks": TICKS,
        "agents": [{"reached": i == 1} for i in range(3)],
    }
    out.append(("result", keys.WORLD_RESULT, {"json": json.dumps(result)}))
    return out


@pytest.fixture
def recording(tmp_path) -> Path:
    path = tmp_path / "run.mcap"
    # As the launcher writes it: the scenario file (relative to the project) and the drone radius.
    meta = {"scenario": "synthetic", "radius": 0.15, "scenario_file": "scenarios/empty-crossing.yaml"}
    with RecordingWriter(path, meta) as w:
        for kind, key, msg in run_messages():
            w.add(key, codec.encode(kind, msg))
    return path


# --- pure conversions (no rerun needed) ----------------------------------------------------------------


def test_scan_points_are_the_offsets_plus_the_drone_position():
    msg = scan(1, 2)
    pts = scene.scan_points_world(msg)
    assert pts.dtype == np.float32 and pts.shape == (50, 3)
    np.testing.assert_allclose(pts, np.asarray(msg["points"]) + msg["position"], atol=1e-5)


def test_a_trajectory_is_sampled_on_its_bspline_from_the_first_to_the_last_control_point():
    msg = traj(0, 0)
    path = scene.sample_trajectory(msg, samples=11)
    cp = np.asarray(msg["control_points"])
    assert path.shape == (11, 3)
    np.testing.assert_allclose(path[0], cp[0], atol=1e-9)  # clamped: it starts and ends on them
    np.testing.assert_allclose(path[-1], cp[-1], atol=1e-9)
    np.testing.assert_allclose(path, BSpline(1.0).evaluate(cp, np.linspace(0, 1, 11)), atol=1e-12)


def test_comm_edges_join_flying_drones_within_r_only():
    p = np.array([[0, 0, 0], [3.9, 0, 0], [0, 4.0, 0], [0, 0, 2], [50, 0, 0]], dtype=float)
    st = ["flying", "flying", "flying", "killed", "flying"]
    edges = {tuple(e) for e in scene.comm_edges(p, st, radius=4.0)}
    # 0-1 at 3.9 m, 0-2 at exactly R (inclusive); 1-2 at 5.6 m; 3 is killed; 4 is far off.
    assert edges == {(0, 1), (0, 2)}
    assert scene.comm_edges(np.zeros((0, 3)), [], 4.0).shape == (0, 2)
    with pytest.raises(ValueError, match="2 positions but 1 statuses"):
        scene.comm_edges(p[:2], st[:1], 4.0)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


@pytest.mark.parametrize("axis", [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 1], [-1, 2, -0.5]])
def test_cylinder_quaternions_turn_z_onto_the_axis(axis):
    a = np.array(axis, dtype=float) / np.linalg.norm(axis)
    (q,) = scene.z_to_axis_quaternions(np.array([axis], dtype=float))
    assert np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(_rotate(q, np.array([0.0, 0.0, 1.0])), a, atol=1e-12)


def test_obstacles_split_by_shape_and_motion_with_the_messages_size_layout():
    batches = {(b.shape, b.moving): b for b in scene.obstacle_batches(obstacles(0))}
    assert set(batches) == {("cylinders", False), ("spheres", True), ("boxes", False)}
    cyl = batches["cylinders", False]
    np.testing.assert_allclose(cyl.half_sizes, [[0.3, 0.3, 5.0]])  # radius, radius, half length
    np.testing.assert_allclose(batches["spheres", True].half_sizes, [[0.4, 0.4, 0.4]])
    np.testing.assert_allclose(batches["boxes", False].half_sizes, [[0.5, 0.5, 0.5]])
    assert batches["spheres", True].index.tolist() == [1]


def test_a_scene_without_obstacles_gives_no_batches():
    empty = {k: np.zeros((0, 3)) for k in ("centers", "sizes", "axes")}
    assert scene.obstacle_batches({**empty, "shapes": np.zeros(0), "motion": np.zeros((0, 7))}) == []


def test_saliency_colours_run_from_blue_to_yellow_and_clip():
    c = scene.saliency_colors(np.array([0.0, 0.5, 1.0, 7.0, np.nan]))
    assert c.shape == (5, 4) and c.dtype == np.uint8
    assert c[0].tolist() == [20, 30, 110, 255] and c[2].tolist() == [255, 230, 60, 255]
    assert c[3].tolist() == c[2].tolist() and c[4].tolist() == c[0].tolist()


def test_path_trails_come_in_pieces_that_join_up():
    trails = scene.PathTrails(chunk_ticks=3)
    got = [trails.add(0, [float(i), 0.0, 0.0]) for i in range(7)]
    assert [k for k, _ in got] == [0, 0, 0, 1, 1, 2, 2]
    assert got[2][1][:, 0].tolist() == [0, 1, 2]
    assert got[4][1][:, 0].tolist() == [2, 3, 4]  # the next piece starts where the last ended
    assert got[6][1][:, 0].tolist() == [4, 5, 6]


def test_run_geometry_reads_r_from_the_recorded_scenario_and_lets_flags_win():
    d, r, source = geometry.run_geometry({"radius": 0.2, "scenario_file": "scenarios/empty-crossing.yaml"})
    assert d == 0.2 and r == 4.0 and source.startswith("scenario ")
    assert geometry.run_geometry({"sensing_range": 6.0, "radius": 0.2}) == (0.2, 6.0, "the recording")
    assert geometry.run_geometry({}, comm_radius=2.5, radius=0.1) == (0.1, 2.5, "given")
    assert geometry.run_geometry(None)[1] == 4.0  # live, nothing known: the default sensing range
    # The recording's own figures need no scenario file (it may be gone from this checkout).
    gone = {"sensing_range": 5.0, "radius": 0.1, "scenario_file": "scenarios/no-such.yaml"}
    assert geometry.run_geometry(gone) == (0.1, 5.0, "the recording")


def test_a_recording_without_its_geometry_is_an_error_naming_the_flags(tmp_path):
    # No run metadata (python -m comms.recorder writes none), or a command line only: no guessing.
    for info in ({}, {"argv": ["--scenario", "scenarios/empty-crossing.yaml"]}):
        with pytest.raises(geometry.GeometryError, match="--scenario FILE, or --comm-radius and --radius"):
            geometry.run_geometry(info)
    assert geometry.run_geometry({}, scenario="scenarios/empty-crossing.yaml")[2] == "scenario empty-crossing"
    with pytest.raises(geometry.GeometryError, match=r"no-such\.yaml \(from the recording's run metadata\)"):
        geometry.run_geometry({"scenario_file": "scenarios/no-such.yaml"})
    bad = tmp_path / "bad.yaml"
    bad.write_text("not: [a scenario")
    with pytest.raises(geometry.GeometryError, match="bad.yaml \\(from --scenario\\) does not load"):
        geometry.run_geometry({}, scenario=bad)


def test_run_geometry_takes_the_scenario_the_recording_names(tmp_path):
    text = (ROOT / "scenarios" / "empty-crossing.yaml").read_text()
    assert "range: 4.0" in text
    wide = tmp_path / "wide.yaml"
    wide.write_text(text.replace("range: 4.0", "range: 6.5"))
    info = {"scenario_file": str(wide), "argv": ["--scenario", "scenarios/empty-crossing.yaml"]}
    _, r, source = geometry.run_geometry(info)
    assert r == 6.5 and source.startswith("scenario ")  # the metadata's file; a command line is not read


def test_event_lines_name_who_said_it():
    text, level = scene.event_text(keys.WORLD_EVENTS, event(3, "collision", 1, "obstacle:4"))
    assert level == "ERROR" and "drone 1 collision with obstacle:4" in text and "[world]" in text
    assert "[launcher]" in scene.event_text(keys.LAUNCH_KILLS, event(-1, "killed", 2))[0]


def test_without_the_extra_the_error_names_it(monkeypatch, recording, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` now fails, as when not installed
    with pytest.raises(rerun_stream.VizUnavailable, match=r"pip install -e \.\[viz\]"):
        rerun_stream.require_rerun()
    rc = replay.main([str(recording), "--viz", "--save", str(tmp_path / "out.rrd")])
    assert rc == 2 and "pip install -e .[viz]" in capsys.readouterr().err
    assert not (tmp_path / "out.rrd").exists()


def test_viewer_flags_without_viz_are_refused(recording):
    with pytest.raises(SystemExit):
        replay.parse_args([str(recording), "--save", "out.rrd"])


# --- with rerun-sdk --------------------------------------------------------------------------------------


def rrd_rows(path: Path) -> Counter[str]:
    """Rows logged per entity path in an .rrd (read back with rerun's own reader)."""
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


@needs_rerun
def test_a_recording_replays_into_an_rrd_with_every_layer(recording, tmp_path, capsys):
    out = tmp_path / "view.rrd"
    assert replay.main([str(recording), "--viz", "--save", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "R = 4 m (scenario empty-crossing)" in printed
    rows = rrd_rows(out)
    assert rows["/world/drones"] == TICKS
    assert rows["/world/drones/0/scan"] == TICKS and rows["/world/drones/0/plan"] == TICKS
    assert rows["/world/drones/1/scan"] == 3 + 1  # three scans, then cleared when it reached its goal
    assert rows["/world/comms"] == TICKS - 1 + 1  # 0-1 edge while both fly, then a clear
    assert rows["/world/obstacles/static/cylinders"] == 1 and rows["/world/obstacles/static/boxes"] == 1
    assert rows["/world/obstacles/moving/spheres"] == TICKS
    assert rows["/world/goals/2"] == 1 and rows["/world/paths/0/0"] == TICKS
    assert rows["/events"] == 3  # reached, the launcher's kill notice, the result


@needs_rerun
def test_a_recording_without_run_metadata_needs_the_geometry_flags(tmp_path, capsys):
    path = tmp_path / "bare.mcap"  # as python -m comms.recorder writes one: no run metadata
    with RecordingWriter(path) as w:
        for kind, key, msg in run_messages():
            w.add(key, codec.encode(kind, msg))
    out = tmp_path / "view.rrd"
    assert replay.main([str(path), "--viz", "--save", str(out)]) == 2
    assert "give --scenario FILE, or --comm-radius and --radius" in capsys.readouterr().err
    assert not out.exists()
    argv = [
        str(path),
        "--viz",
        "--save",
        str(out),
        "--scenario",
        str(ROOT / "scenarios" / "empty-crossing.yaml"),
    ]
    assert replay.main(argv) == 0 and rrd_rows(out)["/world/drones"] == TICKS


@needs_rerun
def test_until_stops_the_view_at_that_sim_time(recording, tmp_path):
    out = tmp_path / "view.rrd"
    assert replay.main([str(recording), "--viz", "--save", str(out), "--until", str(1.5 / 15)]) == 0
    rows = rrd_rows(out)
    assert rows["/world/drones"] == 2 and "/events" not in rows


@needs_rerun
def test_the_live_viewer_draws_what_the_bus_delivers(tmp_path):
    from comms.bus import Bus
    from comms.session import Router

    out = tmp_path / "live.rrd"
    rec = rerun_stream.open_stream(save=out)
    view = swarm_viz.SwarmViz(rec, radius=0.15, comm_radius=4.0)
    with Router() as router:
        stats: list[live.LiveStats] = []
        thread = threading.Thread(
            target=lambda: stats.append(live.view_live(router.options(), view, duration_s=20, quiet=True))
        )
        thread.start()
        with Bus(router.options(), name="fake-world") as bus:
            # Subscriptions propagate asynchronously: repeat the first tick's poses until one is drawn.
            deadline = time.monotonic() + 10
            while view.counts["poses"] == 0 and time.monotonic() < deadline:
                bus.publish("poses", keys.WORLD_POSES, poses(0))
                time.sleep(0.05)
            time.sleep(0.5)  # and the rest of its subscriptions, declared beside that one
            for kind, key, msg in run_messages():
                bus.publish(kind, key, msg)
            thread.join(timeout=15)
    rerun_stream.close_stream(rec)
    assert not thread.is_alive() and stats[0].got_result  # it stopped at the world's result
    assert view.counts["scan"] == sum(1 for kind, _, _ in run_messages() if kind == "scan")
    rows = rrd_rows(out)
    assert rows["/world/drones/2/plan"] == TICKS and rows["/world/obstacles/moving/spheres"] == TICKS


@needs_rerun
@pytest.mark.slow
def test_swarm_viz_draws_the_whole_run_into_a_file(tmp_path):
    """swarm.py --viz FILE.rrd: the viewer subscribes before the world starts, so it draws every
    tick of the run, then ends with the run."""
    import subprocess

    out = tmp_path / "view.rrd"
    argv = [sys.executable, str(ROOT / "launch" / "swarm.py"), "--n", "4", "--sim-time", "--timeout", "5"]
    argv += ["--planner", "direct"]
    argv += ["--scenario", str(ROOT / "scenarios" / "empty-crossing.yaml"), "--quiet"]
    argv += ["--out", str(tmp_path / "runs"), "--viz", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3D view exited" not in done.stderr and "has not subscribed" not in done.stdout
    (run,) = (tmp_path / "runs").iterdir()
    ticks = json.loads((run / "result.json").read_text())["ticks"]
    assert rrd_rows(out)["/world/drones"] == ticks + 1  # the poses of ticks 0 .. ticks, none missed
