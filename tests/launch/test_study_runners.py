"""launch/evaluation/runners.py: the same tiny study flown in a local pool, as Ray tasks on a local Ray
instance, and through the real processes (launch/swarm.py in sim time) gives the same rows."""

from __future__ import annotations

import pytest

from launch.evaluation.study import (
    FlightOptions,
    PlannerSpec,
    Protocol,
    StudyError,
    read_rows,
    run_study,
    swarm_flags,
)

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


def test_distributed_refuses_what_the_runtime_cannot_fly():
    learned = PlannerSpec("learned", "learned", checkpoint="m.pt")
    with pytest.raises(StudyError, match="no-constraint-row"):
        swarm_flags(learned, FlightOptions(constraint_row=False))
    with pytest.raises(StudyError, match="no runtime agent"):
        swarm_flags(PlannerSpec("expert-projected", "expert-projected"), FlightOptions())
    assert swarm_flags(learned, FlightOptions()) == (
        "--planner", "learned", "--checkpoint", "m.pt", "--corridor", "off",
    )  # fmt: skip
    expert = swarm_flags(PlannerSpec("expert", "expert", budget_s=0.35), FlightOptions())
    assert expert == ("--planner", "expert", "--budget-s", "0.35")
    with pytest.raises(StudyError, match="narrow-passages"):
        swarm_flags(learned, FlightOptions(narrow_passages=True))
