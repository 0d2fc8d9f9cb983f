"""bench_expert() runs and reports what it says; a whole forest mission (slow)."""

from pathlib import Path

import pytest
from expert_test_helpers import DRONE

from agent.expert.benchmarks import bench_expert
from agent.inprocess import run_inprocess
from agent.planners.expert import ExpertPlanner
from world.scenarios import expand, load_scenario

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def test_bench_expert_reports_replan_percentiles():
    out = bench_expert(ticks=2)
    assert out["agents"] == 8 and out["replans"] == 16
    assert 0 < out["replan_ms"]["p50"] <= out["replan_ms"]["p99"] <= out["replan_ms"]["max"]
    assert abs(out["density"] - 0.10) < 0.01


@pytest.mark.slow
def test_the_training_forest_mission_succeeds():
    expanded = expand(load_scenario(SCENARIOS / "forest-d10-n8.yaml"), seed=1)
    result = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i))
    assert result["success"], [(a["id"], a["status"], a["collisions"]) for a in result["agents"]]
