"""The `expert` planner: privileged inputs, check-recheck keeping the previous plan, and what it returns
to publish (ExpertPlan's world-frame trajectory)."""

import dataclasses

import numpy as np
import pytest
from expert_test_helpers import DRONE, obstacles_msg, scan_at

from agent.expert.config import ExpertConfig
from agent.planners.expert import ExpertPlan, ExpertPlanner
from agent.scan_guide import ScanGuide
from comms.messages import PlanStatus
from comms.trajectory import control_points_from_q


def traj_msg(cp: np.ndarray, t0: float = 0.0, tick: int = 0) -> dict:
    return {"tick": tick, "t0": t0, "duration": 1.0, "control_points": cp, "status": "ok"}


def fly(planner: ExpertPlanner, scan) -> ExpertPlan:
    return planner.project(scan, planner.infer(scan, {}))


def test_planner_attributes():
    planner = ExpertPlanner(DRONE, agent_id=3)
    assert (planner.name, planner.uses_layers, planner.privileged) == ("expert", False, True)


def test_plans_ok_and_returns_its_world_frame_trajectory():
    planner = ExpertPlanner(DRONE, agent_id=0)
    planner.observe_obstacles(obstacles_msg([{"shape": "sphere", "center": [20, 20, 20], "radius": 0.3}]))
    scan = scan_at([1.0, 2.0, 3.0], [11.0, 2.0, 3.0], t=0.5)
    plan = fly(planner, scan)
    assert plan.status is PlanStatus.OK
    assert plan.t0 == 0.5 and plan.duration == 1.0
    np.testing.assert_allclose(plan.control_points_world, control_points_from_q(plan.q) + scan.position)
    assert plan.control_points_world[-1, 0] > 2.0  # heads for the goal (+x)
    assert planner.previous is not None and planner.previous.t0 == 0.5


def test_ignores_its_own_trajectory():
    planner = ExpertPlanner(DRONE, agent_id=1)
    planner.observe_trajectory(1, traj_msg(np.zeros((10, 3))))
    assert planner._trajectories == {}


def test_check_recheck_keeps_the_previous_plan_when_a_conflicting_trajectory_arrives():
    planner = ExpertPlanner(DRONE, agent_id=1)
    planner.observe_obstacles(obstacles_msg([]))
    first = fly(planner, scan_at([0, 0, 0], [10, 0, 0]))
    assert first.status is PlanStatus.OK

    # Next tick: plan, then (during the optimisation) a lower-id drone commits a trajectory parked
    # right on the candidate's path.
    scan = scan_at(first.control_points_world[0], [10, 0, 0], t=1 / 15, tick=1)
    inference = planner.infer(scan, {})
    candidate = control_points_from_q(inference.q_star) + scan.position
    blocker = np.tile(candidate[5], (10, 1))
    planner.observe_trajectory(0, traj_msg(blocker, t0=1 / 15, tick=1))
    plan = planner.project(scan, inference)
    assert plan.status is PlanStatus.PREVIOUS
    assert plan.t0 == first.t0  # the previous commit, unchanged
    np.testing.assert_array_equal(plan.control_points_world, first.control_points_world)
    assert planner.previous.t0 == first.t0

    # With that trajectory known before planning, the drone plans around it (or waits): no conflict.
    scan2 = scan_at(first.control_points_world[0], [10, 0, 0], t=2 / 15, tick=2)
    plan2 = fly(planner, scan2)
    if plan2.status is PlanStatus.OK:
        assert (
            planner.expert.conflicts(plan2.control_points_world, scan2.t, dict(planner._trajectories)) == []
        )


def test_a_non_conflicting_trajectory_passes_the_check():
    planner = ExpertPlanner(DRONE, agent_id=2)
    planner.observe_obstacles(obstacles_msg([]))
    scan = scan_at([0, 0, 0], [10, 0, 0])
    inference = planner.infer(scan, {})
    planner.observe_trajectory(0, traj_msg(np.tile([0.0, 8.0, 0.0], (10, 1))))  # far away
    assert planner.project(scan, inference).status is PlanStatus.OK


def test_with_nothing_feasible_and_no_previous_plan_it_hovers():
    planner = ExpertPlanner(DRONE, agent_id=0)
    # Boxed in: a sphere obstacle around the drone leaves no candidate apart from it.
    planner.observe_obstacles(obstacles_msg([{"shape": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.1}]))
    plan = fly(planner, scan_at([0.0, 0.0, 0.0], [10, 0, 0]))
    assert plan.status is PlanStatus.BRAKING
    np.testing.assert_allclose(plan.control_points_world, 0.0, atol=1e-6)
    # Next tick, still nothing: the previous (hover) plan is kept.
    plan2 = fly(planner, scan_at([0.0, 0.0, 0.0], [10, 0, 0], t=1 / 15, tick=1))
    assert plan2.status is PlanStatus.PREVIOUS and plan2.t0 == 0.0


def test_previous_plan_refit_keeps_the_initial_conditions():
    planner = ExpertPlanner(DRONE, agent_id=0)
    planner.observe_obstacles(obstacles_msg([]))
    first = fly(planner, scan_at([0, 0, 0], [10, 0, 0]))
    spline = DRONE.spline
    t = 1 / 15
    p, v = (spline.evaluate(first.control_points_world, t, k)[0] for k in (0, 1))
    scan = scan_at(p, [10, 0, 0], velocity=v, t=t, tick=1)
    scan = type(scan)(
        **{**scan.__dict__, "acceleration": spline.evaluate(first.control_points_world, t, 2)[0]}
    )
    kept = planner._keep_previous(scan)
    cp = control_points_from_q(kept.q)
    np.testing.assert_allclose(spline.evaluate(cp, 0.0, 1)[0], v, atol=1e-9)
    # And follows the previous plan's remainder closely.
    later = spline.evaluate(first.control_points_world, t + 0.5)[0] - p
    np.testing.assert_allclose(spline.evaluate(cp, 0.5)[0], later, atol=0.05)


def test_the_scan_scope_heads_where_the_learners_scan_guide_points():
    """guidance_scope "scan": the expert's target is the ScanGuide's aim on its own scan (the learned
    planner's goal feature), so it is the one expert that reads the LiDAR."""
    rng = np.random.default_rng(0)
    wall = np.stack([np.full(600, 2.0), rng.uniform(-1.1, 1.9, 600), rng.uniform(-3, 3, 600)], axis=1)
    position, goal = np.array([0.0, 0.0, 1.0]), np.array([15.0, 0.0, 1.0])
    scan = dataclasses.replace(scan_at(position, goal), points=wall.astype(np.float32))
    planner = ExpertPlanner(DRONE, expert_config=ExpertConfig(guidance_scope="scan"))
    assert planner.reads_scan and not ExpertPlanner(DRONE).reads_scan
    expected = ScanGuide(DRONE.sensing_range).aim(wall, goal - position)
    np.testing.assert_allclose(planner._target(scan, None), position + expected)
    assert np.linalg.norm(expected) == pytest.approx(DRONE.sensing_range)  # at the full reach
    assert expected[1] < -0.5  # round the wall's nearer end
