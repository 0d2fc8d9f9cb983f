"""launch/evaluation/runners.py: the same tiny study flown in a local pool, as Ray tasks on a local Ray
instance, and through the real processes (launch/swarm.py in sim time) gives the same rows."""

from __future__ import annotations

import pytest

from agent.planners import DroneConfig
from agent.planners.settings import settings_from_args
from launch import swarm
from launch.collect import DEFAULT_SCENARIO
from launch.evaluation.study import (
    FlightOptions,
    PlannerSpec,
    Protocol,
    StudyError,
    planner_settings,
    read_rows,
    run_study,
    swarm_flags,
)
from world.scenarios import load_scenario

# Two drones, one mission a scene (forest and corridor), 3 s of sim time: `direct` flies straight at its
# goal, so the outcome is decided by the world alone and every runner must agree on it.
TINY = Protocol("tiny", (2,), (0.05,), base_n=2, base_density=0.05, missions=2, timeout_s=3.0)
COMPARED = ("scenario", "seed", "n_agents", "success", "reached", "collisions", "collisions_per_agent")


def _outcomes(out) -> list[tuple]:
    return sorted(tuple(row[f] for f in COMPARED) for row in read_rows(out / "missions.csv"))


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("pool")
    run_study(TINY, ["direct"], out, workers=2, quiet=True)
    return _outcomes(out)


@pytest.mark.slow
def test_ray_tasks_give_the_pool_s_rows(in_process, tmp_path):
    pytest.importorskip("ray", reason="the optional cluster extra (pip install -e '.[cluster]')")
    report = run_study(TINY, ["direct"], tmp_path, ray_address="local", quiet=True)
    assert report["flown"] == 2
    assert _outcomes(tmp_path) == in_process


@pytest.mark.slow
def test_distributed_missions_give_the_in_process_rows(in_process, tmp_path):
    report = run_study(TINY, ["direct"], tmp_path, distributed=True, quiet=True)
    assert report["flown"] == 2
    assert _outcomes(tmp_path) == in_process
    runs = sorted((tmp_path / "distributed" / "runs").glob("*/*/result.json"))
    assert len(runs) == 2  # each mission a real run folder, kept beside the study


def test_distributed_flies_every_setting_the_runtime_can_and_refuses_the_rest():
    """swarm.py gets each row's settings written out; swarm.py, and each agent after it, resolves them
    back to what the in-process row flies."""
    scene = load_scenario(DEFAULT_SCENARIO)
    drone = DroneConfig.from_scenario(scene)
    learned = PlannerSpec("learned", "learned", checkpoint="m.pt")
    with pytest.raises(StudyError, match="flies in process only"):
        swarm_flags(PlannerSpec("expert-projected", "expert-projected"), scene, FlightOptions())
    assert swarm_flags(learned, scene, FlightOptions()) == (
        "--planner", "learned", "--checkpoint", "m.pt", "--corridor", "0.3", "--corridor-share", "0.5",
        "--guide-every", "1", "--qp", "proxqp", "--gnn-layers", "torch",
    )  # fmt: skip
    expert = swarm_flags(PlannerSpec("expert", "expert", budget_s=0.35), scene, FlightOptions())
    assert expert[:4] == ("--planner", "expert", "--budget-s", "0.35")
    options = FlightOptions(corridor="off", constraint_row=False, narrow_passages=True, guidance="sensed")
    for spec in (learned, PlannerSpec("direct", "direct"), PlannerSpec("expert", "expert", budget_s=0.35)):
        flags = swarm_flags(spec, scene, options)
        parsed = settings_from_args(swarm.parse_args(list(flags)), drone, sim_time=True)
        assert parsed == planner_settings(spec, scene, options)
