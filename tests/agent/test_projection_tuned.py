"""Projector's `tuned` option (agent/projection.py), which ProxQP gets where it serves real time
(make_projector with warm_start=True): every problem on proxsuite's PrimalDualLDLT backend with the
duality gap checked, infeasibility reports confirmed on PrimalLDLT. Sim time keeps its settings;
tuned answers are the sim-time ones within the solver's tolerance, with the same statuses."""

import numpy as np
import proxsuite
import pytest

import agent.projection as projection
from agent.projection import Projector
from agent.projection_daqp import make_projector
from comms.messages import PlanStatus
from launch.benchmarks.projection_replay import synthetic_calls
from tests.agent.test_projection_warm_corridor import LIMITS, SPLINE, all_calls, assert_feasible, cost

DENSE = proxsuite.proxqp.dense


@pytest.fixture(scope="module")
def flights():
    return synthetic_calls(n_drones=3, n_ticks=60, seed=13)


def test_real_time_proxqp_is_tuned_and_sim_time_is_not():
    assert make_projector("proxqp", SPLINE, LIMITS, warm_start=True).tuned
    assert not make_projector("proxqp", SPLINE, LIMITS, warm_start=False).tuned
    assert not Projector(SPLINE, LIMITS).tuned  # the expert's projector


def test_tuned_problems_settings():
    tuned = projection._new_qp(30, 9, 172, 1e-6, tuned=True)
    assert tuned.which_dense_backend() == DENSE.DenseBackend.PrimalDualLDLT
    assert tuned.settings.check_duality_gap
    assert tuned.settings.eps_duality_gap_abs == 1e-6 and tuned.settings.eps_duality_gap_rel == 0.0
    plain = projection._new_qp(30, 9, 172, 1e-6)
    assert plain.which_dense_backend() == DENSE.DenseBackend.PrimalLDLT  # Automatic's choice here
    assert not plain.settings.check_duality_gap


def test_tuned_matches_sim_time(flights):
    """Every call of the flights and the hard calls, warm and tuned against the sim-time path: the
    same statuses, the rows kept, the same optimum within ProxQP's tolerance."""
    tuned, cold = {}, {}
    corridor_calls = 0
    for pid, q_star, v0, a0, g, corridor in all_calls(flights):
        t = tuned.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=True, tuned=True))
        c = cold.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=False))
        a, b = t.project(q_star, v0, a0, g, corridor), c.project(q_star, v0, a0, g, corridor)
        assert a.status is b.status, (pid, a.status, b.status)
        assert_feasible(t, a, q_star, v0, a0, g, corridor)
        if a.status is not PlanStatus.BRAKING:
            assert cost(a, q_star) == pytest.approx(cost(b, q_star), rel=1e-3, abs=1e-9)
        corridor_calls += corridor is not None and corridor.n_planes > 0
    assert corridor_calls >= 100


def _box_problem(hi: float, tuned: bool = True):
    """min 1/2 |x|^2 - 3 x_0 with x_0 + x_1 = 1 and lo <= x <= hi: infeasible for hi < 0.5."""
    qp = projection._new_qp(2, 1, 2, 1e-6, tuned=tuned)
    qp.init(
        np.eye(2), np.array([-3.0, 0.0]), np.ones((1, 2)), np.ones(1), np.eye(2), -np.ones(2), np.full(2, hi)
    )
    return qp


def test_infeasibility_confirmed_on_the_other_backend():
    """A confirmed report stays one (None); the check solves the problem the model holds."""
    assert projection._solve(_box_problem(0.4)) is None
    x = projection._confirm_infeasible(_box_problem(0.8))  # feasible: its optimum
    np.testing.assert_allclose(x, [0.8, 0.2], atol=1e-5)
    assert projection._confirm_infeasible(_box_problem(0.4)) is None


def test_a_misreported_infeasibility_is_recovered(monkeypatch):
    """A tuned problem whose solve reports infeasibility falsely gets the confirming solve's answer;
    an untuned one is taken at its word (sim time's behaviour)."""
    original = DENSE.QP.solve

    def misreporting(self):
        original(self)
        if (
            self.settings.check_duality_gap
            and self.which_dense_backend() == DENSE.DenseBackend.PrimalDualLDLT
        ):
            self.results.info.status = proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE

    confirmed = []
    confirm = projection._confirm_infeasible

    def counting(qp):
        confirmed.append(qp)
        return confirm(qp)

    monkeypatch.setattr(DENSE.QP, "solve", misreporting)
    monkeypatch.setattr(projection, "_confirm_infeasible", counting)
    np.testing.assert_allclose(projection._solve(_box_problem(0.8)), [0.8, 0.2], atol=1e-5)
    assert len(confirmed) == 1
    assert projection._solve(_box_problem(0.8, tuned=False)) is not None  # not a tuned problem
    assert len(confirmed) == 1
