"""The expert flies a whole training-forest mission to success (slow). Its replan-time benchmark
is tested in tests/launch/benchmarks/test_expert.py."""

from pathlib import Path

import pytest
from expert_test_helpers import DRONE

from agent.planners.expert import ExpertPlanner
from launch.evaluation.inprocess import run_inprocess
from world.scenarios import expand, load_scenario

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


@pytest.mark.slow
def test_the_training_forest_mission_succeeds():
    expanded = expand(load_scenario(SCENARIOS / "forest-d10-n8.yaml"), seed=1)
    result = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i))
    assert result["success"], [(a["id"], a["status"], a["collisions"]) for a in result["agents"]]
