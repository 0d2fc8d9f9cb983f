"""Recorded runs in Foxglove (launch/viewing/foxglove_mcap.py, launch/replay.py --foxglove): a real
two-drone run with a kill and moving obstacles is converted and read back with the mcap package: the
channels and their schemas, every recorded scan, trajectory and event accounted for, sim-time stamps,
the bytes of the points and poses; malformed inputs give clear errors. The conversion tests skip without
the optional extra (pip install -e .[foxglove]); the layout and the missing-extra error always run."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from comms import keys
from comms.recording import RecordingError, RecordingWriter, iter_messages, key_class, read_recording
from launch import replay
from launch.viewing import foxglove_layout
from launch.viewing import foxglove_mcap as fm

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"
REPLAY = ROOT / "launch" / "replay.py"


@pytest.fixture(scope="module")
def fg():
    return pytest.importorskip("foxglove", reason="the optional 'foxglove' extra: pip install -e .[foxglove]")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """The default scene (static and moving obstacles) with two drones, drone 1 killed at 1 s (the
    direct planner's drone 0 then meets an obstacle there: a collision); about 5 s of wall time."""
    out = tmp_path_factory.mktemp("runs")
    proc = subprocess.run(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", "--record", "--planner", "direct"]
        + ["--n", "2", "--sim-time", "--timeout", "4", "--kill", "1@1.0"],
        capture_output=True,
        text=True,
        timeout=120,
        start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    (folder,) = out.iterdir()
    return folder


@pytest.fixture(scope="module")
def converted(fg, run, tmp_path_factory) -> tuple[fm.ConversionReport, Path]:
    out = tmp_path_factory.mktemp("fox") / "run-foxglove.mcap"
    return fm.convert(run, out, path_piece_ticks=10), out  # a flight of several path pieces


def read_back(path: Path) -> tuple[dict[str, str], dict[str, list], list, list]:
    """({topic: schema name}, {topic: [messages]}, metadata records, attachments) of an MCAP file."""
    schemas: dict[str, str] = {}
    messages: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            schemas[channel.topic] = schema.name if schema is not None else ""
            messages[channel.topic].append(message)
        metadata = list(reader.iter_metadata())
        attachments = list(reader.iter_attachments())
    return schemas, dict(messages), metadata, attachments


def test_every_channel_has_foxglove_schema(converted, run):
    report, out = converted
    schemas, messages, _, _ = read_back(out)
    expected = {
        fm.TF_TOPIC: "foxglove.FrameTransforms",
        fm.ATTITUDE_TOPIC: "foxglove.FrameTransform",
        fm.PATHS_TOPIC: "foxglove.SceneUpdate",
        fm.PATH_HISTORY_TOPIC: "foxglove.SceneUpdate",
        fm.DRONES_TOPIC: "foxglove.SceneUpdate",
        fm.GOALS_TOPIC: "foxglove.SceneUpdate",
        fm.STATIC_OBSTACLES_TOPIC: "foxglove.SceneUpdate",
        fm.MOVING_OBSTACLES_TOPIC: "foxglove.SceneUpdate",
        fm.EVENTS_TOPIC: "foxglove.Log",
        fm.METRICS_TOPIC: "pcswarm.Metrics",
    }
    for agent in (0, 1):
        expected[fm.scan_topic(agent)] = "foxglove.PointCloud"
        expected[fm.plan_topic(agent)] = "foxglove.SceneUpdate"
    assert schemas == expected
    # The report says what the file holds.
    assert {t: (c.schema, c.messages) for t, c in report.channels.items()} == {
        t: (schemas[t], len(m)) for t, m in messages.items()
    }
    assert report.out_bytes == out.stat().st_size and report.wall_s > 0 and report.drones == [0, 1]
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encodings.pop(fm.METRICS_TOPIC) == "json" and set(encodings.values()) == {"protobuf"}


def test_every_recorded_message_is_accounted_for(converted, run):
    report, out = converted
    _, messages, _, _ = read_back(out)
    rec = read_recording(run / "run.mcap")
    by_class = rec.counts_by_class()
    assert report.input_counts == by_class and report.unaccounted() == {} and report.undecodable == {}
    assert {"scan", "traj", "poses", "obstacles", "event", "kill", "presence", "result"} <= set(by_class)
    # Scans: one cloud per recorded scan of that drone, plus one empty cloud when it stopped flying.
    result = json.loads((run / "result.json").read_text())
    assert report.scan_clears == 2  # both drones stopped flying (killed, and collided or timed out)
    for agent in (0, 1):
        recorded = sum(1 for m in rec.messages if m.key == keys.scan(agent))
        assert recorded > 5
        assert len(messages[fm.scan_topic(agent)]) == recorded + 1
        commits = sum(1 for m in rec.messages if m.key == keys.traj(agent))
        assert len(messages[fm.plan_topic(agent)]) == commits + 1  # + the deletion
        assert result["agents"][agent]["commits"] == commits
    assert by_class["scan"] == result["measurements"]["messages"]["scans_published"]
    # Poses: one /tf, /paths, /metrics message each (paths from the second tick, with two points).
    assert len(messages[fm.TF_TOPIC]) == len(messages[fm.METRICS_TOPIC]) == by_class["poses"]
    assert len(messages[fm.PATHS_TOPIC]) == by_class["poses"] - 1
    assert len(messages[fm.MOVING_OBSTACLES_TOPIC]) == by_class["obstacles"]
    assert len(messages[fm.STATIC_OBSTACLES_TOPIC]) == 1
    # Events: the world's, the launcher's kill notice, presence changes and the result, one line each.
    lines = sum(by_class.get(k, 0) for k in ("event", "kill", "stop", "presence", "result"))
    assert len(messages[fm.EVENTS_TOPIC]) == lines
    assert len(result["events"]) == by_class["event"]
    assert "killed" in [e["kind"] for e in result["events"]]


def test_timestamps_are_the_sim_clock_and_monotone_per_channel(converted, run):
    report, out = converted
    _, messages, _, _ = read_back(out)
    result = json.loads((run / "result.json").read_text())
    t_end_ns = fm.ns_of(result["t_end"])
    for topic, msgs in messages.items():
        times = [m.log_time for m in msgs]
        assert times == sorted(times), topic
        assert all(0 <= t <= t_end_ns for t in times), (topic, times[-1], t_end_ns)  # not wall time
    poses = [msg for _, msg in read_recording(run / "run.mcap").of_kind("poses")]
    assert [m.log_time for m in messages[fm.TF_TOPIC]] == [fm.ns_of(p["t"]) for p in poses]
    assert report.sim_span_s == (0.0, pytest.approx(result["t_end"]))
    # The kill is logged at the world's sim time of it.
    killed = [e for e in result["events"] if e["kind"] == "killed"][0]
    assert fm.ns_of(killed["t"]) in [m.log_time for m in messages[fm.EVENTS_TOPIC]]


def test_scans_and_poses_carry_the_recorded_numbers(converted, run):
    _, out = converted
    _, messages, _, _ = read_back(out)
    scans = [msg for m, msg in read_recording(run / "run.mcap").of_kind("scan", keys.scan(0))]
    clouds = messages[fm.scan_topic(0)]
    for msg, cloud in zip(scans, clouds, strict=False):
        points = np.asarray(msg["points"], dtype="<f4").tobytes()  # offsets from the drone: its frame
        assert points in cloud.data and b"drone_0" in cloud.data
    assert b"drone_0" in clouds[-1].data and len(clouds[-1].data) < 100  # the clear: no points
    poses = [msg for _, msg in read_recording(run / "run.mcap").of_kind("poses")]
    for msg, tf in zip(poses, messages[fm.TF_TOPIC], strict=True):
        for p in np.asarray(msg["positions"]):
            assert all(struct.pack("<d", float(c)) in tf.data for c in p if c != 0.0)
    # The flown path: the last history and the last recent piece hold every pose of the flight.
    flown = [msg["positions"][0] for msg in poses if msg["statuses"][0] == "flying"]
    assert len(flown) > 3 * 10
    last = messages[fm.PATH_HISTORY_TOPIC][-1].data + messages[fm.PATHS_TOPIC][-1].data
    for p in flown:
        assert all(struct.pack("<d", float(c)) in last for c in p if c != 0.0)
    metrics = [json.loads(m.data) for m in messages[fm.METRICS_TOPIC]]
    assert [m["tick"] for m in metrics] == [p["tick"] for p in poses]
    assert all("min_obstacle_distance_m" in m for m in metrics[:-1])  # the collided drone is left out
    assert None not in [v for m in metrics for v in m.values()]  # absent, not null: one type per field
    assert metrics[-1]["flying"] == 0 and metrics[0]["flying"] == 2


def test_metadata_holds_the_run_and_its_result(converted, run):
    report, out = converted
    _, _, metadata, attachments = read_back(out)
    records = {m.name: m.metadata for m in metadata}
    rec = read_recording(run / "run.mcap", kinds=frozenset())
    assert records["run"] == rec.metadata["run"]
    result = json.loads((run / "result.json").read_text())
    assert records["result"]["success"] == json.dumps(result["success"])
    assert records["result"]["reached"] == f"{sum(a['reached'] for a in result['agents'])}/2"
    assert json.loads(records["conversion"]["input_counts"]) == report.input_counts
    (attached,) = attachments
    assert attached.name == "result.json" and json.loads(attached.data) == result


def test_undecodable_messages_are_counted_not_dropped(fg, run, tmp_path):
    bad = tmp_path / "run.mcap"
    with RecordingWriter(bad, {"radius": 0.15}) as w:
        for m in iter_messages(run / "run.mcap"):
            if m.kind != "presence":
                w.add(m.key, m.data)
        w.add(keys.scan(0), b"\x81\xa1v\x01")  # msgpack, but not a scan
        w.add(keys.traj(1), b"not msgpack at all")
    report = fm.convert(bad, tmp_path / "out.mcap")
    assert report.undecodable == {"scan": 1, "traj": 1} and report.unaccounted() == {}
    assert "swarm/0/scan" in report.errors["scan"] and "swarm/1/traj" in report.errors["traj"]
    assert "undecodable [scan 1, traj 1]" in report.summary()


def test_malformed_inputs_give_clear_errors_and_leave_no_output(fg, run, tmp_path):
    out = tmp_path / "out.mcap"
    text = tmp_path / "notes.mcap"
    text.write_text("not an MCAP file\n")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        fm.convert(text, out)
    empty = tmp_path / "empty" / "run.mcap"
    RecordingWriter(empty, {"radius": 0.15}).close()
    with pytest.raises(RecordingError, match=r"empty.*run\.mcap: an empty recording"):
        fm.convert(empty.parent, out)  # a run folder works as the recording
    with pytest.raises(RecordingError, match="holds no run.mcap"):
        fm.convert(tmp_path, out)
    chunked = tmp_path / "chunked.mcap"  # the run again, in small chunks, so that a cut keeps some
    with RecordingWriter(chunked, {"radius": 0.15}, chunk_size=32 * 1024) as w:
        for m in iter_messages(run / "run.mcap"):
            if m.kind == "presence":
                w.presence(m.key, json.loads(m.data)["alive"])
            else:
                w.add(m.key, m.data)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(chunked.read_bytes()[: chunked.stat().st_size // 2])
    with pytest.raises(RecordingError, match=r"truncated\.mcap: truncated MCAP recording"):
        fm.convert(truncated, out)
    assert not out.exists() and not list(tmp_path.glob("*.part"))
    with pytest.raises(ValueError, match="overwrite the recording"):
        fm.convert(run / "run.mcap", run / "run.mcap")
    # What a crash left: converted up to its last complete chunk when asked.
    report = fm.convert(truncated, out, allow_truncated=True)
    assert not report.complete and report.unaccounted() == {} and out.is_file()


def test_replay_foxglove_prints_a_summary(fg, run, tmp_path):
    out = tmp_path / "view.mcap"
    proc = subprocess.run(
        [sys.executable, str(REPLAY), str(run), "--foxglove", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    (line,) = proc.stdout.strip().splitlines()
    assert line.startswith(f"replay: wrote {out}") and "foxglove.PointCloud" in line and "sim time" in line
    assert out.is_file()
    with pytest.raises(SystemExit):
        replay.parse_args([str(run), "--foxglove", str(out), "--viz"])


def test_without_the_extra_the_error_names_it(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run.mcap"
    RecordingWriter(run).close()
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove now raises ImportError
    with pytest.raises(fm.FoxgloveUnavailable, match=r"pip install -e \.\[foxglove\]"):
        fm.convert(run, tmp_path / "out.mcap")
    assert replay.main([str(run), "--foxglove", str(tmp_path / "out.mcap")]) == 2
    assert "pip install -e .[foxglove]" in capsys.readouterr().err
    assert not (tmp_path / "out.mcap").exists()


def test_the_committed_layout_is_the_generated_one():
    path = ROOT / "docs" / "foxglove-layout.json"
    doc = json.loads(path.read_text())
    assert doc == foxglove_layout.layout(), "regenerate with foxglove_layout.write_layout(path)"
    assert set(doc) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    panels = doc["configById"]
    topics = panels["3D!swarm"]["topics"]
    for t in (fm.PATHS_TOPIC, fm.STATIC_OBSTACLES_TOPIC, fm.MOVING_OBSTACLES_TOPIC, fm.scan_topic(15)):
        assert topics[t]["visible"]
    assert panels["RosOut!events"]["topicToRender"] == fm.EVENTS_TOPIC
    plotted = {
        p["value"].split(".")[1] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]
    }
    assert plotted <= set(fm.METRICS_SCHEMA["properties"])

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(panels)


def test_cylinder_orientation_turns_z_onto_the_axis():
    for axis in ([0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 1], [-1, 2, -0.5]):
        a = np.array(axis, dtype=float) / np.linalg.norm(axis)
        x, y, z, w = fm.z_to_axis(np.array(axis, dtype=float))
        u = np.array([x, y, z])
        v = np.array([0.0, 0.0, 1.0])
        rotated = v + 2 * np.cross(u, np.cross(u, v) + w * v)
        np.testing.assert_allclose(rotated, a, atol=1e-12)


def test_key_classes_cover_what_the_converter_reads():
    # Every class a recording can hold is either converted or skipped for a stated reason.
    classes = {
        key_class(k, keys.kind_for_key(k)) for k in (keys.WORLD_CLOCK, keys.LAUNCH_KILLS, keys.scan(1))
    }
    classes |= {"layer", "unknown", "presence", "traj", "poses", "obstacles", "event", "result", "stop"}
    assert classes <= fm.CONVERTED | set(fm.SKIPPED_WHY)
    assert not (fm.CONVERTED & set(fm.SKIPPED_WHY))
