"""agent/plan_replay.py: a flight recorded through the real processes in sim time, replayed through
fresh planners, plans exactly what the agents sent; other planner settings do not."""

import subprocess
import sys
from pathlib import Path

import pytest

from agent import __main__ as agent_main
from agent.plan_replay import read_flight, replay
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "default.yaml"
MODEL = ROOT / "models" / "forest-d10-n8.pt"
FLAGS = ["--planner", "learned", "--corridor", "0.3", "--corridor-share", "0.5", "--guide-every", "2",
         "--qp", "daqp", "--gnn-layers", "numpy"]  # fmt: skip


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    argv = [sys.executable, str(ROOT / "launch" / "swarm.py"), "--n", "4", "--sim-time", "--timeout", "2",
            "--scenario", str(SCENARIO), "--checkpoint", str(MODEL), *FLAGS,
            "--out", str(out), "--quiet"]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, start_new_session=True)
    assert done.returncode == 0, done.stderr
    return read_flight(sorted(out.glob("*/run.mcap"))[-1])


def planners(*flags: str):
    scenario = load_scenario(SCENARIO)

    def make(agent_id: int):
        ids = ["--id", str(agent_id), "--scenario", str(SCENARIO), "--checkpoint", str(MODEL)]
        args = agent_main.parse_args([*ids, *flags, "--sim-time"])
        return agent_main.planner_from_args(args, scenario)

    return make


@pytest.mark.slow
def test_a_sim_time_flight_replays_exactly(flight):
    assert flight.agents == [0, 1, 2, 3]
    report = replay(flight, planners(*FLAGS))
    # 2 s at 15 Hz: every agent answered every tick, and the replay sent the same, bit for bit.
    assert report.plans == report.checked == sum(len(t) for t in flight.trajectories.values()) >= 4 * 25
    assert report.identical == report.checked and report.first_difference is None
    summary = report.summary()
    assert summary["plan_cpu_ms"]["mean"] > 0
    assert {"guide", "pointnet", "layers", "qp"} <= set(summary["stage_cpu_ms"])


@pytest.mark.slow
def test_other_settings_do_not_replay_the_flight(flight):
    other = [f if f != "2" else "1" for f in FLAGS]  # the guide's route every tick, not every 2nd
    report = replay(flight, planners(*other), agents=[0])
    assert report.identical < report.checked
    assert report.first_difference["agent"] == 0 and report.first_difference["max_gap_m"] > 0
