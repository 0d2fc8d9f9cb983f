"""End-to-end runs of launch/swarm.py: real router, world and agent processes on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"

# Crossing paths whose crossings are separated in time: drone 0 passes the origin about 1.6 s in,
# drone 1 (starting 9 m out) about 3 s in, drone 2 and 3 fly parallel lanes far from both.
CROSSING = """\
version: 1
name: timed-crossing
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 20
world: {generator: none}
agents:
  placement: explicit
  explicit:
    - {start: [-5.0, 0.0, 2.0], goal: [5.0, 0.0, 2.0]}
    - {start: [0.0, -9.0, 2.0], goal: [0.0, 9.0, 2.0]}
    - {start: [-6.0, 6.0, 2.0], goal: [6.0, 6.0, 2.0]}
    - {start: [6.0, -6.0, 2.0], goal: [-6.0, -6.0, 2.0]}
"""


def planner_args(args: tuple[str, ...]) -> tuple[str, ...]:
    """The runtime tests fly the `direct` test planner unless they name one: swarm.py's own default is
    the shipped model (tests/launch/test_swarm_default_model.py tests that choice)."""
    return args if "--planner" in args else ("--planner", "direct", *args)


def run_swarm(
    tmp_path: Path, *args: str, timeout: float = 240
) -> tuple[subprocess.CompletedProcess, dict | None]:
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", *planner_args(args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        start_new_session=True,
    )
    results = sorted(out.glob("*/result.json"))
    return proc, (json.loads(results[-1].read_text()) if results else None)


def start_swarm(out: Path, *args: str) -> subprocess.Popen:
    """swarm.py in the background, its own session, output on one text pipe."""
    return subprocess.Popen(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", *planner_args(args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def processes_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line contains text (our run folders are unique)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            pids.append(int(entry.name))
    return pids


@pytest.fixture
def crossing(tmp_path: Path) -> Path:
    path = tmp_path / "crossing.yaml"
    path.write_text(CROSSING)
    return path


def without_measurements(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in ("measurements", "processes")}


@pytest.mark.slow
def test_direct_planner_flies_crossing_scene_to_success(tmp_path, crossing):
    proc, result = run_swarm(
        tmp_path, "--n", "4", "--planner", "direct", "--sim-time", "--scenario", str(crossing)
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert result["success"], json.dumps(result["agents"], indent=1)
    assert all(a["reached"] and not a["collided"] for a in result["agents"])
    assert result["planner"] == "direct" and result["mode"] == "sim_time"
    assert "SUCCESS" in proc.stdout and "router at tcp/127.0.0.1:" in proc.stdout
    lidar = result["measurements"]["lidar_round_ms"]  # the world times each round of scans
    assert 0 < lidar["p50"] <= lidar["max"] and "world LiDAR round p50" in proc.stdout
    # Sim time: every trajectory flown answers the tick flown, and no agent waits for a plan slot.
    answered = sum(a["answered"] for a in result["answers"].values())
    assert result["measurements"]["commit_age_ticks"] == {"mean": 0.0, "counts": {"0": answered}}
    assert not any("slot_wait_ms" in a for a in result["measurements"]["agents"].values())
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_direct_along_the_scan_guide_reaches_the_agents(tmp_path, crossing):
    proc, result = run_swarm(
        tmp_path,
        "--n", "4", "--planner", "direct", "--sim-time", "--scenario", str(crossing),
        "--corridor", "0.3", "--goal-source", "scan_guide",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "planner 'direct' along the scan guide" in proc.stdout
    assert result["success"], json.dumps(result["agents"], indent=1)


@pytest.mark.slow
def test_collision_is_detected_end_to_end(tmp_path):
    proc, result = run_swarm(
        tmp_path, "--planner", "direct", "--sim-time", "--scenario", str(ROOT / "scenarios" / "collide.yaml")
    )
    assert proc.returncode == 0, proc.stderr
    assert not result["success"]
    collided = [a for a in result["agents"] if a["collided"]]
    assert len(collided) == 2
    assert collided[0]["collisions"][0]["with"] == "agent:1"
    assert 0.5 < collided[0]["collisions"][0]["t"] < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("share, collides", [(1.0, True), (0.5, False)])
def test_head_on_drones_inside_scan_corridors(tmp_path, share, collides):
    """The head-on scene with --corridor: claiming the space up to each return (share 1) treats the
    other drone as static and both fly into the same space; claiming half (a buffered Voronoi
    cell) keeps them apart."""
    proc, result = run_swarm(
        tmp_path,
        "--planner",
        "direct",
        "--corridor",
        "0.3",
        "--corridor-share",
        str(share),
        "--sim-time",
        "--scenario",
        str(ROOT / "scenarios" / "collide.yaml"),
    )
    assert proc.returncode == 0, proc.stderr
    collided = [a["collided"] for a in result["agents"]]
    assert any(collided) == collides, json.dumps(result["agents"], indent=1)


@pytest.mark.slow
def test_sim_time_runs_are_deterministic(tmp_path, crossing):
    _, first = run_swarm(tmp_path / "a", "--n", "4", "--sim-time", "--scenario", str(crossing), "--seed", "3")
    _, second = run_swarm(
        tmp_path / "b", "--n", "4", "--sim-time", "--scenario", str(crossing), "--seed", "3"
    )
    assert json.dumps(without_measurements(first), sort_keys=True) == json.dumps(
        without_measurements(second), sort_keys=True
    )


def test_bad_scenario_fails_before_any_process_starts(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(CROSSING.replace("rate_hz: 15", "rate_hz: fast"))
    proc, result = run_swarm(tmp_path, "--scenario", str(bad), timeout=60)
    assert proc.returncode == 2
    assert "sensing.rate_hz" in proc.stderr and "bad.yaml" in proc.stderr
    assert result is None and not (tmp_path / "runs").exists()


def test_bad_kill_spec_is_rejected(tmp_path, crossing):
    proc, _ = run_swarm(tmp_path, "--scenario", str(crossing), "--kill", "two@3", timeout=60)
    assert proc.returncode == 2 and "ID@SECONDS" in proc.stderr
    proc, _ = run_swarm(tmp_path, "--scenario", str(crossing), "--n", "4", "--kill", "9@3", timeout=60)
    assert proc.returncode == 2 and "only agents 0..3" in proc.stderr


@pytest.mark.slow
def test_killing_an_agent_mid_run(tmp_path, crossing):
    proc, result = run_swarm(
        tmp_path, "--n", "4", "--sim-time", "--scenario", str(crossing), "--kill", "2@3.0"
    )
    assert proc.returncode == 0, proc.stderr
    killed = result["agents"][2]
    assert killed["killed"]["reason"] == "killed" and 3.0 <= killed["killed"]["t"] < 4.0
    assert killed["status"] == "killed"
    others = [a for a in result["agents"] if a["id"] != 2]
    assert all(a["reached"] for a in others), "the others carry on"
    assert result["processes"]["agent-2"]["killed_on_purpose"]
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_interrupt_stops_every_child(tmp_path, crossing):
    out = tmp_path / "runs"
    proc = start_swarm(out, "--n", "4", "--scenario", str(crossing), "--timeout", "60")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(processes_mentioning(str(out))) < 5:
            time.sleep(0.2)
        assert len(processes_mentioning(str(out))) >= 5, "world and 4 agents should be up"
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and processes_mentioning(str(out)):
        time.sleep(0.1)
    assert not processes_mentioning(str(out)), "no orphans after Ctrl-C"


def test_the_pace_is_checked_before_any_process_starts(tmp_path, crossing):
    proc, _ = run_swarm(tmp_path, "--scenario", str(crossing), "--rtf", "2", timeout=60)
    assert proc.returncode == 2 and "--rtf" in proc.stderr and "[0.25, 1]" in proc.stderr
    proc, _ = run_swarm(tmp_path, "--scenario", str(crossing), "--rtf", "auto", "--sim-time", timeout=60)
    assert proc.returncode == 2 and "real time only" in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_a_paced_clock_flies_the_mission_at_that_pace(tmp_path, crossing):
    proc, result = run_swarm(
        tmp_path, "--n", "4", "--scenario", str(crossing), "--timeout", "3", "--rtf", "0.5", timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    rtf = result["measurements"]["real_time_factor"]
    assert rtf["setting"] == "0.5" and rtf["final"] == 0.5 and not rtf["changes"]
    # Each tick lasts twice its sim time on the wall clock (a slow machine can only make it slower).
    assert 0.3 < rtf["achieved"] <= 0.5 + 1e-3
    assert result["measurements"]["wall_s"] >= 2 * result["t_end"] - 0.1
    assert "x real time" in proc.stdout


@pytest.mark.slow
def test_sixteen_agents_in_real_time(tmp_path):
    proc, result = run_swarm(tmp_path, "--n", "16", "--timeout", "20", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert result["n_agents"] == 16 and result["mode"] == "real_time"
    # Every agent planned and its trajectories reached the world, in time or late: how many were in
    # time is reported, not judged (a shared 2-core box sets it: on a slow one the worst agent of 16
    # answered none of its ticks in time, and the CI run beside an evaluation hit exactly that).
    delivered = [a["answered"] + a["late"] for a in result["answers"].values()]
    assert len(delivered) == 16 and min(delivered) > 0, result["answers"]
    assert "answered in time" in proc.stdout
    # Real time flies late trajectories too: the ages count every one taken, in time (0) or not.
    ages = result["measurements"]["commit_age_ticks"]
    assert sum(ages["counts"].values()) == sum(delivered) and ages["mean"] >= 0
    assert "trajectories, their scans" in proc.stdout
    # Real time's default plan slots: every agent planned holding one.
    agents = result["measurements"]["agents"]
    assert len(agents) == 16 and all(a["slot_wait_ms"]["p50"] >= 0 for a in agents.values())
    assert not processes_mentioning(str(tmp_path))


def test_crossing_fixture_is_a_valid_scenario(crossing):
    from world.scenarios import expand, load_scenario

    expanded = expand(load_scenario(crossing))
    assert expanded.n_agents == 4


def test_swarm_help_lists_the_flags():
    proc = subprocess.run([sys.executable, str(SWARM), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for flag in (
        "--n",
        "--scenario",
        "--planner",
        "--seed",
        "--sim-time",
        "--timeout",
        "--out",
        "--listen",
        "--kill",
    ):
        assert flag in proc.stdout


@pytest.mark.slow
def test_monitor_attaches_to_a_running_swarm(tmp_path, crossing):
    out = tmp_path / "runs"
    swarm = start_swarm(out, "--n", "4", "--scenario", str(crossing), "--timeout", "20")
    try:
        endpoint = config = None
        for line in swarm.stdout:
            if "router at " in line:
                endpoint = line.split("router at ")[1].split()[0]
                config = line.split("--config ")[1].split(")")[0]  # the run's subscribe-only monitor.json5
                break
        assert endpoint and endpoint.startswith("tcp/127.0.0.1:") and config.endswith("monitor.json5")
        monitor = subprocess.run(
            [sys.executable, str(ROOT / "launch" / "monitor.py"), "--config", config, "--once", "4"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert monitor.returncode == 0, monitor.stderr
        table = monitor.stdout
        assert "speed" in table and "rates (msg/s)" in table
        rows = [line for line in table.splitlines() if line[:3].strip().isdigit()]
        assert len(rows) == 4, table
    finally:
        swarm.send_signal(signal.SIGINT)
        swarm.wait(timeout=60)
    assert not processes_mentioning(str(out))


def test_planner_choices_are_checked_before_any_process_starts(tmp_path, crossing):
    proc, _ = run_swarm(tmp_path, "--scenario", str(crossing), "--planner", "magic", timeout=60)
    assert proc.returncode == 2 and "argument --planner: invalid choice: 'magic'" in proc.stderr
    # A drone no shipped model was trained for (the Crazyflie scene at twice its speed limit): there
    # the learned planner needs a checkpoint.
    text = (ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml").read_text()
    assert "v_max: [1.0, 1.0, 1.0]" in text
    faster = tmp_path / "fast-crazyflie.yaml"
    faster.write_text(text.replace("v_max: [1.0, 1.0, 1.0]", "v_max: [2.0, 2.0, 2.0]"))
    proc, _ = run_swarm(tmp_path, "--scenario", str(faster), "--planner", "learned", timeout=60)
    assert proc.returncode == 2 and "needs --checkpoint" in proc.stderr and "v_max" in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_agents_that_cannot_start_end_the_run_with_their_error(tmp_path, crossing):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    started = time.monotonic()
    proc, result = run_swarm(
        tmp_path,
        "--scenario",
        str(crossing),
        "--planner",
        "learned",
        "--checkpoint",
        str(corrupt),
        timeout=120,
    )
    assert proc.returncode == 1 and result["completed"] is False
    assert "before the run started" in proc.stderr and "corrupt.pt" in proc.stderr
    assert time.monotonic() - started < 50, "must not wait for the world's 60 s start-up timeout"
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_expert_avoids_the_head_on_collision_through_the_runtime(tmp_path):
    # The same scene in which the direct planner collides (test_collision_is_detected_end_to_end).
    proc, result = run_swarm(
        tmp_path, "--planner", "expert", "--sim-time", "--scenario", str(ROOT / "scenarios" / "collide.yaml")
    )
    assert proc.returncode == 0, proc.stderr
    assert result["success"], json.dumps(result["agents"], indent=1)
    assert min(a["min_distance_agents_m"] for a in result["agents"]) > 0.3  # 2d = 0.3 m
    assert not processes_mentioning(str(tmp_path))


def test_sim_time_run_with_loss_and_delay_records_its_faults(tmp_path):
    """Lockstep: a lost scan or traj costs the world one --tick-deadline wait (the agent flies its
    previous plan that tick); the delay only stretches wall time. Same seed, same drops."""
    scenario = str(ROOT / "scenarios" / "empty-crossing.yaml")
    faulty = ("--loss", "0.1", "--delay-ms", "50", "--tick-deadline", "0.2")
    proc, result = run_swarm(tmp_path, "--scenario", scenario, "--sim-time", *faulty, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "swarm: faults: layer/traj/scan: delay 50 ms" in proc.stdout
    faults = result["measurements"]["faults"]
    assert faults["seed"] == 0
    assert faults["classes"]["traj"] == {"delay_ms": 50.0, "jitter_ms": 0.0, "loss": 0.1}
    assert result["measurements"]["messages"]["world"]["fault_dropped"] > 0  # trajs, at the world
    agents = result["measurements"]["agents"]
    assert sum(a["messages"]["fault_dropped"] for a in agents.values()) > 0
    assert all(a["messages"]["fault_delayed"] > 0 for a in agents.values())
    answered = [a["answered"] / a["asked"] for a in result["answers"].values()]
    assert min(answered) < 1.0  # some ticks lost a scan or a traj
    # A late trajectory is dropped in sim time, not flown: none is counted among those taken.
    assert set(result["measurements"]["commit_age_ticks"]["counts"]) == {"0"}


def test_the_summary_says_when_agents_fall_behind_real_time():
    from launch.run.summary import headroom_line

    result = {
        "measurements": {
            "cpu_s": 3.0,
            "wall_s": 10.0,
            "agents": {"0": {"cpu_s": 5.0, "wall_s": 10.0}, "1": {"cpu_s": 7.0, "wall_s": 10.0}},
        }
    }
    behind = headroom_line(result, 0.9, 0.995)
    assert "FELL BEHIND" in behind and "min 90%" in behind and "2 agents 1.2 cores, the world 0.3" in behind
    assert "FELL BEHIND" in headroom_line(result, 0.98, 0.985)  # the mean below 99 %
    kept = headroom_line(result, 0.98, 0.995)
    assert kept.startswith("swarm: real time kept") and "2 agents 1.2 cores" in kept
    # A paced run names its pace, and the pace it achieved.
    result["measurements"]["real_time_factor"] = {"setting": "auto", "achieved": 0.42, "final": 0.4}
    kept = headroom_line(result, 0.99, 0.995)
    assert kept.startswith("swarm: the clock (--rtf auto) kept") and "0.42x real time" in kept


def test_the_summary_says_how_old_the_flown_trajectories_were():
    from launch.run.summary import age_line

    line = age_line({"mean": 0.75, "counts": {"0": 2, "1": 1, "3": 1}})
    assert "took 4 trajectories" in line and "0.75 ticks older" in line and "75% at most one tick old" in line
