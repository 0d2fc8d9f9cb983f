"""launch/benchmarks/projection_replay.py --solvers: the four projectors on the same calls."""

from agent.projection import Projector
from launch.benchmarks.projection_replay import (
    SOLVER_PROJECTORS,
    OSQPProjector,
    compare_solvers,
    report_solvers,
    synthetic_calls,
)
from tests.agent.test_projection_warm_corridor import LIMITS, SPLINE


def test_compare_solvers_on_synthetic_calls():
    calls = synthetic_calls(n_drones=1, n_ticks=20, seed=3)
    stats = compare_solvers(calls, SPLINE, LIMITS, repeats=2)
    assert list(stats["solvers"]) == list(SOLVER_PROJECTORS)
    daqp = stats["solvers"]["DAQP"]
    assert daqp["statuses_as_daqp"] == len(calls) and daqp["p50_over_daqp"] == 1.0
    for name, s in stats["solvers"].items():
        assert s["statuses_as_daqp"] >= len(calls) - 1, name
        assert s["cost_above_daqp_max"] < 1e-2, name
    table = report_solvers(stats)
    assert table.count("\n| ") == 2 + len(SOLVER_PROJECTORS)  # header, separator, a row each


def test_the_projectors_compared():
    plain, tuned = (SOLVER_PROJECTORS[name](SPLINE, LIMITS) for name in list(SOLVER_PROJECTORS)[:2])
    assert type(plain) is type(tuned) is Projector
    assert plain.warm_start and tuned.warm_start and tuned.tuned and not plain.tuned
    assert isinstance(SOLVER_PROJECTORS["OSQP"](SPLINE, LIMITS), OSQPProjector)
