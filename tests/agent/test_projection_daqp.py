"""DAQP's projection (agent/projection_daqp.py) against ProxQP's on the corridor flights and the hard
calls of test_projection_warm_corridor.py: the same statuses, every row kept, an optimum that
satisfies the KKT conditions on its own multipliers, and the same bits for the same call.
(test_projection.py runs its optimality, limits and fallback tests on both solvers.)"""

import daqp
import numpy as np
import pytest

import agent.projection_daqp as projection_daqp
from agent.planners import DroneConfig, make_planner
from agent.projection import Projector
from agent.projection_daqp import QP_SOLVERS, DAQPProjector, make_projector
from comms.messages import PlanStatus
from launch.benchmarks.projection_replay import synthetic_calls
from tests.agent.test_projection_warm_corridor import (
    LIMITS,
    SPLINE,
    all_calls,
    assert_feasible,
    cost,
    hard_calls,
)


@pytest.fixture(scope="module")
def flights():
    return synthetic_calls(n_drones=3, n_ticks=60, seed=12)


def test_same_statuses_and_optimum_as_proxqp(flights):
    """Every call of the flights and the hard calls: DAQP's status is ProxQP's (sim-time path), its
    result keeps every row the status promises, and where both are OK its cost is ProxQP's within
    ProxQP's tolerance (ProxQP at eps_abs 1e-6 may stop a little above the optimum, or a hair
    outside a row and so a little below it)."""
    ours, theirs = {}, {}
    corridor_calls = 0
    for pid, q_star, v0, a0, g, corridor in all_calls(flights):
        d = ours.setdefault(pid, DAQPProjector(SPLINE, LIMITS))
        p = theirs.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=False))
        a, b = d.project(q_star, v0, a0, g, corridor), p.project(q_star, v0, a0, g, corridor)
        assert a.status is b.status, (pid, a.status, b.status)
        assert_feasible(d, a, q_star, v0, a0, g, corridor)
        if a.status is PlanStatus.OK:
            assert cost(a, q_star) == pytest.approx(cost(b, q_star), rel=1e-3, abs=1e-9)
        corridor_calls += corridor is not None and corridor.n_planes > 0
    assert corridor_calls >= 100


def test_solution_satisfies_kkt_conditions(flights, monkeypatch):
    """The optimum, not just a feasible point: q - q* + M^T lam = 0 for DAQP's multipliers lam, each
    multiplier on an inequality row pushing only on a bound the solution is at (lam > 0: upper,
    lam < 0: lower)."""
    seen = []
    solve = daqp.solve

    def recording_solve(h, f, m, hi, lo, sense):
        out = solve(h, f, m, hi, lo, sense)
        seen.append((f, np.array(m), hi, lo, sense, out))
        return out

    monkeypatch.setattr(projection_daqp.daqp, "solve", recording_solve)
    projector = DAQPProjector(SPLINE, LIMITS)
    for _, q_star, v0, a0, g, corridor in all_calls(flights):
        projector.project(q_star, v0, a0, g, corridor)
    checked = active = 0
    for f, m, hi, lo, sense, (x, _, flag, info) in seen:
        if flag != 1:
            continue
        lam = np.asarray(info["lam"])
        np.testing.assert_allclose(x + f + m.T @ lam, 0.0, atol=1e-7)
        rows = m @ x
        inequality = sense != 5
        assert np.all(rows[inequality & (lam > 1e-9)] >= hi[inequality & (lam > 1e-9)] - 1e-7)
        assert np.all(rows[inequality & (lam < -1e-9)] <= lo[inequality & (lam < -1e-9)] + 1e-7)
        checked += 1
        active += bool(np.any(inequality & (np.abs(lam) > 1e-9)))
    assert checked >= 100 and active >= 50, (checked, active)


def test_same_call_same_bits(flights):
    """No state between calls: one call answered by a fresh projector and by one that has solved a
    whole flight before gives the same bits."""
    warmed = DAQPProjector(SPLINE, LIMITS)
    for _, q_star, v0, a0, g, corridor in all_calls(flights)[:60]:
        warmed.project(q_star, v0, a0, g, corridor)
    for q_star, v0, a0, g, corridor in hard_calls() + [c[1:6] for c in flights[60:80]]:
        a = warmed.project(q_star, v0, a0, g, corridor)
        b = DAQPProjector(SPLINE, LIMITS).project(q_star, v0, a0, g, corridor)
        assert a.status is b.status
        np.testing.assert_array_equal(a.q, b.q)


def test_solver_by_name():
    assert QP_SOLVERS == ("proxqp", "daqp")
    assert type(make_projector("proxqp", SPLINE, LIMITS)) is Projector
    assert type(make_projector("daqp", SPLINE, LIMITS)) is DAQPProjector
    with pytest.raises(ValueError, match="unknown QP solver 'osqp'; valid: proxqp, daqp"):
        make_projector("osqp", SPLINE, LIMITS)


def test_planners_take_the_solver():
    config = DroneConfig(LIMITS, horizon=1.0, sensing_range=4.0, radius=0.15)
    assert type(make_planner("direct", config).projector) is Projector
    assert type(make_planner("direct", config, qp="daqp").projector) is DAQPProjector
    with pytest.raises(ValueError, match="unknown QP solver"):
        make_planner("direct", config, qp="nope")


def test_recorded_calls_replay_through_both_solvers(flights):
    """projection_replay's recorder (what `bench.py --only shipped` replays) and its comparison of
    ProxQP's projector with DAQP's: every call recorded once, the same statuses, DAQP's rows kept."""
    from launch.benchmarks.projection_replay import compare, recorded_calls

    with recorded_calls() as calls:
        projector, daqp_projector = Projector(SPLINE, LIMITS), DAQPProjector(SPLINE, LIMITS)
        for _, q_star, v0, a0, g, corridor, _ in flights[:40]:
            projector.project(q_star, v0, a0, g, corridor)
            daqp_projector.project(q_star, v0, a0, g, corridor)  # not recorded: DAQP's own
    assert len(calls) == 40 and {c[0] for c in calls} == {0}
    assert Projector.project.__name__ == "project"  # the recorder is gone after the block
    stats = compare(calls, SPLINE, LIMITS, old=Projector, new=DAQPProjector)
    assert stats["statuses_equal"] == 40 and stats["worst_violation"]["new"] < 1e-9
