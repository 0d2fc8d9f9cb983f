"""The planner registry and the direct runtime test planner (no network involved)."""

import numpy as np
import pytest

from agent.planners import DroneConfig, ScanInput, local_goal, make_planner
from agent.projection import Limits
from comms.messages import PlanStatus
from comms.trajectory import control_points_from_q

CONFIG = DroneConfig(limits=Limits([3.5] * 3, [20.0, 20.0, 9.6]), horizon=1.0, sensing_range=4.0, radius=0.15)


def scan_at(position, goal, velocity=(0.0, 0.0, 0.0)) -> ScanInput:
    return ScanInput(
        tick=0,
        t=0.0,
        points=np.zeros((0, 3), np.float32),
        position=np.asarray(position, float),
        velocity=np.asarray(velocity, float),
        acceleration=np.zeros(3),
        quaternion=np.array([1.0, 0, 0, 0]),
        goal=np.asarray(goal, float),
    )


def test_unknown_planner_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid planners: direct, expert, learned"):
        make_planner("magic", CONFIG)


def test_expert_is_privileged_and_checks_its_budget():
    expert = make_planner("expert", CONFIG, agent_id=3, budget_s=0.35)
    assert expert.privileged and not expert.uses_layers
    direct = make_planner("direct", CONFIG)
    assert not direct.privileged and direct.reads_scan
    with pytest.raises(ValueError, match="budget-s must be positive"):
        make_planner("expert", CONFIG, budget_s=0.0)


def test_learned_refuses_to_start_without_a_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="needs a trained checkpoint"):
        make_planner("learned", CONFIG)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        make_planner("learned", CONFIG, checkpoint=str(tmp_path / "missing.pt"))


def test_local_goal_is_projected_on_the_sensing_sphere():
    np.testing.assert_allclose(local_goal(np.array([10.0, 0, 0]), 4.0), [4.0, 0, 0])
    np.testing.assert_allclose(local_goal(np.array([1.0, 2.0, 0]), 4.0), [1.0, 2.0, 0])


def test_direct_planner_heads_for_the_goal_within_limits():
    planner = make_planner("direct", CONFIG)
    scan = scan_at([0, 0, 2], [10, 0, 2], velocity=[0, 1.0, 0])
    plan = planner.project(scan, planner.infer(scan, {}))
    assert plan.status is PlanStatus.OK
    cp = control_points_from_q(plan.q)
    spline = CONFIG.spline
    end = spline.evaluate(cp, 1.0)[0]
    assert end[0] > 1.5 and abs(end[2]) < 0.1, "moves toward +x"
    np.testing.assert_allclose(spline.evaluate(cp, 0.0, 1)[0], [0, 1.0, 0], atol=1e-9)
    speeds = np.abs(spline.evaluate(cp, np.linspace(0, 1, 200), 1))
    assert speeds.max() <= 3.5 + 1e-3


def test_direct_planner_keeps_its_pace_to_a_goal_within_reach_and_holds_there():
    """Beyond reach its guess is the even ramp to the target at the full reach; to a goal 2 m away
    the same spacing (4 m per horizon), holding at the goal from the middle on, not a ramp at half
    the pace (which closes in on the goal exponentially, replanned every tick)."""
    from agent.planners.direct import DirectPlanner

    planner = make_planner("direct", CONFIG)
    far = control_points_from_q(planner.infer(scan_at([0, 0, 2], [10, 0, 2]), {}).q_star)
    np.testing.assert_allclose(far, control_points_from_q(DirectPlanner._ramp_to(np.array([4.0, 0, 0]))))
    near = control_points_from_q(planner.infer(scan_at([0, 0, 2], [2, 0, 2]), {}).q_star)
    steps = np.diff(near[:, 0])
    np.testing.assert_allclose(steps[:4], far[1, 0] - far[0, 0])
    np.testing.assert_allclose(near[5:], [[2.0, 0.0, 0.0]] * 5, atol=1e-12)
    assert near[4, 0] == pytest.approx(2.0 * 4 / 9 * 2)


def test_direct_planner_with_the_scan_guide_goes_round_a_wall():
    rng = np.random.default_rng(0)
    s, z = rng.uniform(-1.5, 1.5, 800), rng.uniform(-3.0, 3.0, 800)
    wall = np.stack([np.full(800, 2.0), s + 0.4, z], axis=1).astype(np.float32)  # ahead, shifted to +y
    scan = ScanInput(**{**scan_at([0, 0, 0], [12, 0, 0]).__dict__, "points": wall})
    straight = make_planner("direct", CONFIG).infer(scan, {})
    guided = make_planner("direct", CONFIG, goal_source="scan_guide").infer(scan, {})
    assert abs(control_points_from_q(straight.q_star)[-1, 1]) < 1e-9  # straight through the wall
    assert control_points_from_q(guided.q_star)[-1, 1] < -0.5  # round its nearer (-y) end
    # Along the guide's direction at the full reach R (the guide's own point is nearer).
    assert np.linalg.norm(control_points_from_q(guided.q_star)[-1]) == pytest.approx(CONFIG.sensing_range)
    with pytest.raises(ValueError, match="goal_source must be one of"):
        make_planner("direct", CONFIG, goal_source="teleport")
