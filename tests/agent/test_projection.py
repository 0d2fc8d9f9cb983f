"""The QP projection of eq. (1): optimality against an independent solver, limits, initial conditions,
the learned row, and the fallbacks on infeasible problems."""

import numpy as np
import osqp
import pytest
from scipy import sparse

from agent.projection import Limits, qp_constraints
from agent.projection_daqp import QP_SOLVERS, make_projector
from comms.messages import PlanStatus
from comms.trajectory import BSpline, control_points_from_q

SPLINE = BSpline(1.0)
LIMITS = Limits(v_max=[3.5, 3.5, 3.5], a_max=[20.0, 20.0, 9.6])


def reference_solution(q_star, v0, a0, g=None):
    """The same QP solved by OSQP (a different algorithm), tightly."""
    c = qp_constraints(SPLINE, LIMITS, v0, a0)
    rows = [c.A, c.C] + ([g[None, :]] if g is not None else [])
    lower = [c.b, c.l] + ([np.array([-np.inf])] if g is not None else [])
    upper = [c.b, c.u] + ([np.array([0.0])] if g is not None else [])
    solver = osqp.OSQP()
    solver.setup(
        P=sparse.eye(30, format="csc"),
        q=-q_star,
        A=sparse.csc_matrix(np.vstack(rows)),
        l=np.concatenate(lower),
        u=np.concatenate(upper),
        eps_abs=1e-9,
        eps_rel=1e-9,
        max_iter=200000,
        polishing=True,
        verbose=False,
    )
    result = solver.solve(raise_error=False)
    return result.x, result.info.status


def assert_optimal(q, ref, q_star):
    """Same optimum as the reference, to ProxQP's tolerance: the cost within 0.5%. These guesses are
    far outside the feasible set (costs around 100); ProxQP at eps_abs 1e-6 stops up to 0.3% above
    the optimum on a few of them, measured against OSQP at 1e-9 with polishing."""
    ours, theirs = np.sum((q - q_star) ** 2), np.sum((ref - q_star) ** 2)
    assert ours <= theirs * (1 + 5e-3) + 1e-6, (ours, theirs)


def check_feasible(q, v0, a0, g=None, slack=1e-3):
    c = qp_constraints(SPLINE, LIMITS, v0, a0)
    np.testing.assert_allclose(c.A @ q, c.b, atol=1e-9)
    assert np.all(c.C @ q <= c.u + slack) and np.all(c.C @ q >= c.l - slack)
    if g is not None:
        assert g @ q <= slack * np.linalg.norm(g)


@pytest.fixture(scope="module", params=QP_SOLVERS)
def projector(request):
    """Both solvers of eq. (1) face the same tests: ProxQP (agent/projection.py) and DAQP."""
    return make_projector(request.param, SPLINE, LIMITS)


def random_problem(rng, scale=2.0):
    return rng.normal(0, scale, 30), rng.uniform(-3, 3, 3), rng.uniform(-8, 8, 3)


def test_matches_independent_solver_without_learned_row(projector):
    rng = np.random.default_rng(0)
    for _ in range(40):
        q_star, v0, a0 = random_problem(rng)
        result = projector.project(q_star, v0, a0)
        assert result.status is PlanStatus.OK
        check_feasible(result.q, v0, a0)
        ref, status = reference_solution(q_star, v0, a0)
        assert status == "solved"
        assert_optimal(result.q, ref, q_star)


def test_matches_independent_solver_with_learned_row(projector):
    rng = np.random.default_rng(1)
    active = 0
    for _ in range(40):
        q_star, v0, a0 = random_problem(rng)
        g = rng.normal(size=30)
        result = projector.project(q_star, v0, a0, g)
        ref, status = reference_solution(q_star, v0, a0, g)
        if status != "solved":
            assert result.status is PlanStatus.FALLBACK
            continue
        assert result.status is PlanStatus.OK
        check_feasible(result.q, v0, a0, g)
        assert_optimal(result.q, ref, q_star)
        active += bool(g @ projector.project(q_star, v0, a0).q > 0)
    assert active >= 5, "the learned row must have been active in a fair share of the cases"


def test_sampled_trajectory_respects_limits(projector):
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 500)
    for _ in range(20):
        q_star, v0, a0 = random_problem(rng, scale=5.0)
        result = projector.project(q_star, v0, a0)
        assert result.status is PlanStatus.OK
        cp = control_points_from_q(result.q)
        assert np.all(np.abs(SPLINE.evaluate(cp, t, 1)) <= LIMITS.v_max + 1e-3)
        assert np.all(np.abs(SPLINE.evaluate(cp, t, 2)) <= LIMITS.a_max + 1e-3)
        np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 0)[0], 0.0, atol=1e-12)
        np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 1)[0], v0, atol=1e-9)
        np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 2)[0], a0, atol=1e-8)


def test_no_false_infeasibility_on_feasible_random_problems(projector):
    # Every problem here is feasible (v0, a0 well inside the limits); none may be reported otherwise.
    rng = np.random.default_rng(3)
    statuses = [projector.project(*random_problem(rng)).status for _ in range(300)]
    assert statuses.count(PlanStatus.OK) == 300


def test_learned_row_that_contradicts_initial_conditions_falls_back(projector):
    v0, a0 = np.array([2.0, 0.0, 0.0]), np.zeros(3)
    # g^T q = q[1] (the second x control point), which the initial velocity pins to > 0: infeasible.
    g = np.zeros(30)
    g[1] = 1.0
    result = projector.project(np.zeros(30), v0, a0, g)
    assert result.status is PlanStatus.FALLBACK
    check_feasible(result.q, v0, a0)


def test_state_beyond_limits_brakes_without_a_jump(projector):
    v0, a0 = np.array([6.0, 0.0, 0.0]), np.array([0.0, 0.0, 30.0])
    result = projector.project(np.zeros(30), v0, a0)
    assert result.status is PlanStatus.BRAKING
    assert np.all(np.isfinite(result.q))
    cp = control_points_from_q(result.q)
    np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 1)[0], v0, atol=1e-9)
    np.testing.assert_allclose(SPLINE.evaluate(cp, 0.0, 2)[0], a0, atol=1e-8)
    speed_end = np.linalg.norm(SPLINE.evaluate(cp, 1.0, 1)[0])
    assert speed_end < 0.5 * np.linalg.norm(v0), "a braking trajectory slows down"


def test_bad_inputs_name_the_field(projector):
    with pytest.raises(ValueError, match="v0 contains NaN"):
        projector.project(np.zeros(30), [np.nan, 0, 0], np.zeros(3))
    with pytest.raises(ValueError, match="q_star must have 30"):
        projector.project(np.zeros(29), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="Limits.a_max"):
        Limits(v_max=[1, 1, 1], a_max=[1, -1, 1])
