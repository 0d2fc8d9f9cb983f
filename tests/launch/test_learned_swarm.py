"""Every drone runs the learned planner as its own process: the wiring end to end (untrained weights,
loaded from a checkpoint the test writes; flight quality comes with training)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.launch.test_swarm import ROOT, processes_mentioning, run_swarm, without_measurements

GRID = """\
version: 1
name: grid-16
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 3
world: {generator: none}
agents:
  placement: explicit
  explicit:
"""


def grid_scenario(path: Path) -> Path:
    # 16 drones 1.5 m apart in a 4 x 4 grid, flying +x: every drone has neighbours within R = 4 m.
    rows = [
        f"    - {{start: [0.0, {y:.1f}, {z:.1f}], goal: [30.0, {y:.1f}, {z:.1f}]}}"
        for y in (0.0, 1.5, 3.0, 4.5)
        for z in (2.0, 3.5, 5.0, 6.5)
    ]
    path.write_text(GRID + "\n".join(rows) + "\n")
    return path


@pytest.fixture
def untrained_checkpoint(tmp_path: Path) -> Path:
    from agent.policy.checkpoint import save_checkpoint
    from agent.policy.config import default_config
    from agent.policy.model import PolicyNet

    return save_checkpoint(tmp_path / "untrained.pt", PolicyNet(default_config()), meta={"trained": False})


@pytest.mark.slow
def test_sixteen_learned_agents_exchange_layer_messages(tmp_path, untrained_checkpoint):
    scenario = grid_scenario(tmp_path / "grid.yaml")
    proc, result = run_swarm(
        tmp_path,
        "--sim-time",
        "--planner",
        "learned",
        "--checkpoint",
        str(untrained_checkpoint),
        "--scenario",
        str(scenario),
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert result["planner"] == "learned" and result["n_agents"] == 16
    agents = result["measurements"]["agents"]
    assert len(agents) == 16
    for stats in agents.values():
        assert stats["planner"] == "learned" and stats["plans"] > 0
        assert stats["mean_neighbours"] >= 2, stats  # messages on swarm/<id>/layer<k> were aggregated
        assert stats["neighbour_wait_timeouts"] == 0, stats
        # The planning thread's CPU per plan: positive, and never above the plan's wall time (plus
        # the trajectory's publication, which the CPU figure includes).
        cpu, wall = stats["plan_cpu_ms"], stats["plan_ms"]
        assert 0 < cpu["p50"] <= wall["p50"] + 1.0 and cpu["p99"] <= wall["p99"] + 1.0, stats
        # Its stages: every one the learned planner reports, and together no more than the whole.
        stages = stats["stage_cpu_ms"]
        assert set(stages) == {"guide", "features", "pointnet", "layers", "corridor", "qp"}, stats
        assert all(ms >= 0 for ms in stages.values()) and sum(stages.values()) <= cpu["mean"] + 1e-6
    assert all(a["answered"] == a["asked"] for a in result["answers"].values())
    assert not processes_mentioning(str(tmp_path))


def test_learned_planner_rejects_a_checkpoint_for_another_drone(tmp_path, untrained_checkpoint):
    crazyflie = ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "agent",
            "--id",
            "0",
            "--scenario",
            str(crazyflie),
            "--planner",
            "learned",
            "--checkpoint",
            str(untrained_checkpoint),
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "trained for another drone" in proc.stderr and "v_max" in proc.stderr


# Two pairs of drones that never come within reach of each other (6.1 m here) and a fifth flying 2 m
# above them from the first pair (flying across its path) towards the second (flying towards it): it
# starts within reach of the first, leaves it and comes within reach of the second, so routes are
# declared and released during the flight.
TWO_PAIRS = """\
version: 1
name: two-pairs
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 6
world: {generator: none}
agents:
  placement: explicit
  explicit:
    - {start: [-4.0, 0.0, 2.0], goal: [8.0, 0.0, 2.0]}
    - {start: [-4.0, 2.0, 2.0], goal: [8.0, 2.0, 2.0]}
    - {start: [0.0, 22.0, 2.0], goal: [0.0, 10.0, 2.0]}
    - {start: [2.0, 22.0, 2.0], goal: [2.0, 10.0, 2.0]}
    - {start: [0.0, -2.0, 4.0], goal: [0.0, 24.0, 4.0]}
"""


@pytest.mark.slow
def test_layer_routes_leave_a_sim_time_run_unchanged(tmp_path):
    """Sim time repeats exactly, so routing the layers of the near drones only must give the very run
    that subscribing to everyone gives: the aggregation never used the far ones. The shipped model
    (untrained weights would not fly the crossing drone anywhere)."""
    scenario = tmp_path / "two-pairs.yaml"
    scenario.write_text(TWO_PAIRS)
    runs = {}
    for routes in ("all", "neighbours"):
        proc, result = run_swarm(
            tmp_path / routes,
            "--sim-time",
            "--planner",
            "learned",
            "--scenario",
            str(scenario),
            "--layer-routes",
            routes,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr + proc.stdout
        agents = result["measurements"]["agents"]
        assert all(stats["neighbour_wait_timeouts"] == 0 for stats in agents.values()), agents
        runs[routes] = (result, agents)
    (everyone, everyone_agents), (near, near_agents) = runs["all"], runs["neighbours"]
    assert json.dumps(without_measurements(everyone), sort_keys=True) == json.dumps(
        without_measurements(near), sort_keys=True
    )
    for i in near_agents:
        assert near_agents[i]["mean_neighbours"] == everyone_agents[i]["mean_neighbours"]
        assert near_agents[i]["messages"]["received"] < everyone_agents[i]["messages"]["received"], i
    crossing = near_agents["4"]["layer_routes"]
    assert crossing["declared"] >= 3 and crossing["released"] >= 1, crossing  # it met both pairs
    assert near_agents["0"]["mean_neighbours"] > 0  # the pairs did hear each other
