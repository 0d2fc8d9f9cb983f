"""The expert's QP keeps the separating planes, the velocity / acceleration limits and the initial
conditions, and the sampling search gives it a feasible start."""

import numpy as np
from expert_test_helpers import DRONE

from agent.expert.config import default_config
from agent.expert.hulls import HullSet
from agent.expert.qp import PlaneQP, PlaneRows
from agent.expert.search import minvo_world_vertices, sample_search, within_limits

SPLINE = DRONE.spline
CONFIG = default_config()


def test_qp_respects_planes_limits_and_initial_conditions():
    qp = PlaneQP(SPLINE, DRONE.limits, CONFIG)
    position = np.array([1.0, 2.0, 3.0])
    v0, a0 = np.array([2.0, -1.0, 0.5]), np.array([3.0, 1.0, -2.0])
    goal_local = np.array([4.0, 0.0, 0.0])
    # A wall x <= 1.8 (world) on every segment, and y >= 1.5 on the last ones.
    segs = np.arange(7)
    planes = PlaneRows(
        np.concatenate([segs, segs[3:]]),
        np.vstack([np.tile([1.0, 0, 0], (7, 1)), np.tile([0, -1.0, 0], (4, 1))]),
        np.concatenate([np.full(7, 1.0 + 0.8), np.full(4, -1.5)]),
    )
    cp = qp.solve(position, v0, a0, goal_local, planes)
    assert cp is not None
    verts = minvo_world_vertices(SPLINE, cp, position)
    assert verts[..., 0].max() <= 1.8 + 1e-3
    assert verts[3:, :, 1].min() >= 1.5 - 1e-3
    assert within_limits(SPLINE, DRONE.limits, cp, 1e-3)
    np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0)[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 1)[0], v0, atol=1e-9)
    np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 2)[0], a0, atol=1e-9)
    # Ends at rest (a kept previous plan then ends safely).
    np.testing.assert_allclose(SPLINE.evaluate(cp, 1.0, 1)[0], 0.0, atol=1e-9)
    # The wall binds: the plan presses against it rather than stopping short.
    assert verts[..., 0].max() > 1.8 - 0.05


def test_qp_without_planes_heads_for_the_local_goal():
    qp = PlaneQP(SPLINE, DRONE.limits, CONFIG)
    cp = qp.solve(
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        np.array([1.0, 0.5, 0.0]),
        PlaneRows(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0)),
    )
    assert cp is not None
    np.testing.assert_allclose(cp[-1], [1.0, 0.5, 0.0], atol=0.05)


def test_qp_reports_infeasible_planes_as_none():
    qp = PlaneQP(SPLINE, DRONE.limits, CONFIG)
    # The start (origin) is on the wrong side of x >= 1 on the first segment: no solution.
    planes = PlaneRows(np.array([0]), np.array([[-1.0, 0.0, 0.0]]), np.array([-1.0]))
    assert qp.solve(np.zeros(3), np.zeros(3), np.zeros(3), np.array([2.0, 0, 0]), planes) is None


def test_search_finds_a_free_feasible_guess_around_a_pillar():
    # A pillar on the straight line to the goal, 1.2 m ahead.
    pts = np.broadcast_to(np.array([[1.2, 0.0, -3.0], [1.2, 0.0, 3.0]]), (1, 7, 2, 3)).copy()
    hulls = HullSet(pts, np.full((1, 7), 0.3 + 0.3), np.array([False]), ("obstacle:0",))
    found = sample_search(
        SPLINE,
        DRONE.limits,
        CONFIG,
        np.zeros(3),
        np.array([2.0, 0, 0]),
        np.zeros(3),
        np.array([4.0, 0, 0]),
        hulls,
    )
    assert found.cp is not None and found.n_free < found.n_feasible
    verts = minvo_world_vertices(SPLINE, found.cp, np.zeros(3))
    # Every vertex outside the grown pillar (its axis is the vertical line x = 1.2, y = 0).
    assert np.min(np.hypot(verts[..., 0] - 1.2, verts[..., 1])) >= 0.6 - 1e-9
    assert within_limits(SPLINE, DRONE.limits, found.cp, 1e-3)
