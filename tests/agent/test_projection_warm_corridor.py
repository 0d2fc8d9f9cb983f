"""Warm mode's corridor projection (persistent corridor problems, the limits-only solve skipped when
the corridor binds, warm solutions checked for misplaced multipliers) against the sim-time path,
and the sim-time path against the code before those changes (launch/benchmarks/projection_replay.py's
LegacyProjector, a verbatim copy): the same problems handed to proxsuite, the same results."""

from types import SimpleNamespace

import numpy as np
import proxsuite
import pytest

import agent.projection as projection
from agent.corridor import Corridor, CorridorConfig, scan_corridor
from agent.projection import FEASIBILITY_SLACK, Limits, Projector
from comms.messages import PlanStatus
from comms.trajectory import BSpline, control_points_from_q, q_from_control_points
from launch.benchmarks.projection_replay import LegacyProjector, synthetic_calls

SPLINE = BSpline(1.0)
LIMITS = Limits(v_max=[3.5, 3.5, 3.5], a_max=[20.0, 20.0, 9.6])
RAMP = np.linspace(0.0, 1.0, 10)[:, None]


@pytest.fixture(scope="module")
def flights():
    """Seeded flights through random forests: 3 drones, 60 ticks each, g on most ticks."""
    return synthetic_calls(n_drones=3, n_ticks=60, seed=11)


def hard_calls():
    """Calls that take every branch: a corridor the drone cannot stop in (relaxed, then braking), a
    learned row that contradicts v0 with and without a corridor, a state beyond the limits, no
    corridor, an empty corridor."""
    config = CorridorConfig(clearance_m=0.3)
    q_star = q_from_control_points(RAMP * np.array([3.0, 0.0, 0.0]))
    fast = np.array([3.0, 0.0, 0.0])
    wall = scan_corridor(np.array([[0.6, 0.0, 0.0]]), config)
    closer = scan_corridor(np.array([[0.4, 0.0, 0.0]]), config)
    trunk = scan_corridor(np.array([[1.0, 0.0, z] for z in np.linspace(-1, 1, 9)]), config)
    empty = Corridor(np.zeros((0, 3)), np.zeros(0), 0.3, True)
    g_contra = np.zeros(30)
    g_contra[1] = 1.0  # g^T q = the second x control point, pinned > 0 by v0
    zero = np.zeros(3)
    return [
        (q_star, fast, zero, None, wall),
        (q_star, fast, zero, None, closer),
        (q_star, np.array([2.0, 0.0, 0.0]), zero, g_contra, trunk),
        (q_star, np.array([2.0, 0.0, 0.0]), zero, g_contra, None),
        (np.zeros(30), np.array([6.0, 0.0, 0.0]), np.array([0.0, 0.0, 30.0]), None, trunk),
        (q_star, zero, zero, np.ones(30), None),
        (q_star, zero, zero, None, empty),
    ]


def all_calls(flights):
    return [(pid, q, v, a, g, c) for pid, q, v, a, g, c, _ in flights] + [
        ("hard", *call) for call in hard_calls()
    ]


def cost(result, q_star):
    return float(np.sum((result.q - q_star) ** 2))


def assert_feasible(projector, result, q_star, v0, a0, g, corridor):
    """Initial conditions exact; OK: every row; FALLBACK: the limits (g dropped, corridor maybe
    relaxed); BRAKING: none promised."""
    assert np.all(np.isfinite(result.q))
    b, q_pinned = projector._pinned_values(v0, a0)
    np.testing.assert_array_equal(result.q[projector._pinned], q_pinned)
    if result.status is PlanStatus.BRAKING:
        return
    assert (np.abs(projector._c_physical @ result.q) - projector._bound_physical).max() <= FEASIBILITY_SLACK
    if result.status is PlanStatus.OK:
        if g is not None:
            assert g @ result.q <= FEASIBILITY_SLACK * np.linalg.norm(g)
        if corridor is not None and corridor.n_planes > 0:
            rows = projector.corridor_rows(corridor)
            assert (rows[0] @ result.q - rows[1]).max() <= FEASIBILITY_SLACK


# ---- the sim-time path: unchanged -------------------------------------------------------------


class _RecordingQP(proxsuite.proxqp.dense.QP):
    """A proxsuite problem that writes down what it is given: its size, every init and update
    (copies of the arrays), and the settings at every solve."""

    trace: list = []

    def __init__(self, *args):
        super().__init__(*args)
        self.trace.append(("new", args))

    def init(self, *args, **kwargs):
        self.trace.append(("init", [None if a is None else np.array(a) for a in args], kwargs))
        return super().init(*args, **kwargs)

    def update(self, *args, **kwargs):
        self.trace.append(("update", args, {k: np.array(v) for k, v in kwargs.items()}))
        return super().update(*args, **kwargs)

    def solve(self, *args):
        s = self.settings
        self.trace.append(("solve", (s.initial_guess, s.eps_abs, s.eps_rel, s.eps_primal_inf, s.max_iter)))
        return super().solve(*args)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def test_sim_time_path_hands_proxsuite_the_same_problems_as_before(flights, monkeypatch):
    """warm_start=False: call by call, the same problems (every array bit for bit), in the same
    order, with the same settings, as the legacy code; and the same statuses and iterations."""
    monkeypatch.setattr(proxsuite.proxqp.dense, "QP", _RecordingQP)
    projectors: dict = {}
    for pid, q_star, v0, a0, g, corridor in all_calls(flights):
        if pid not in projectors:
            projectors[pid] = [cls(SPLINE, LIMITS, warm_start=False) for cls in (LegacyProjector, Projector)]
        traces, results = [], []
        for projector in projectors[pid]:
            _RecordingQP.trace = []
            results.append(projector.project(q_star, v0, a0, g, corridor))
            traces.append(_RecordingQP.trace)
        assert _same(traces[0], traces[1])
        assert results[0].status is results[1].status
        assert results[0].iterations == results[1].iterations


def test_sim_time_results_equal_the_legacy_code(flights):
    """The outputs agree up to ProxQP's last bits, which vary with heap alignment even between two
    instances of the same code (comms/messages.py's WIRE_QUANTUM_M absorbs them): so not
    np.array_equal but 1e-9, as tests/launch/test_collect.py."""
    legacy, current = {}, {}
    statuses = set()
    for pid, q_star, v0, a0, g, corridor in all_calls(flights):
        old = legacy.setdefault(pid, LegacyProjector(SPLINE, LIMITS, warm_start=False))
        new = current.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=False))
        a, b = old.project(q_star, v0, a0, g, corridor), new.project(q_star, v0, a0, g, corridor)
        assert a.status is b.status and a.iterations == b.iterations
        np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-9)
        statuses.add(b.status)
    assert statuses == {PlanStatus.OK, PlanStatus.FALLBACK, PlanStatus.BRAKING}


# ---- warm mode: the same results as cold, to solver tolerance -----------------------------------


def test_warm_corridor_results_match_cold(flights):
    """Warm and sim-time projectors on the same seeded flights: the same statuses, every row kept,
    and the same optimum to solver tolerance (ProxQP at eps_abs 1e-6; measured within 1e-4)."""
    warm, cold = {}, {}
    orders = {"limits first": 0, "full problem first": 0}
    for pid, q_star, v0, a0, g, corridor in all_calls(flights):
        w = warm.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=True))
        c = cold.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=False))
        if corridor is not None and corridor.n_planes > 0:
            orders["full problem first" if w._corridor_binds else "limits first"] += 1
        a, b = w.project(q_star, v0, a0, g, corridor), c.project(q_star, v0, a0, g, corridor)
        assert a.status is b.status
        assert_feasible(w, a, q_star, v0, a0, g, corridor)
        if a.status is PlanStatus.OK:
            assert cost(a, q_star) == pytest.approx(cost(b, q_star), rel=1e-3, abs=1e-9)
    assert min(orders.values()) >= 5, orders


def test_warm_fallbacks_match_cold():
    """The fallbacks (g dropped, relaxed corridor, braking) in warm mode, reached both ways: after
    a call whose corridor bound (the full problem first) and after one whose did not."""
    config = CorridorConfig(clearance_m=0.3)
    binding = scan_corridor(np.array([[1.5, 0.0, z] for z in np.linspace(-1, 1, 9)]), config)
    far = scan_corridor(np.array([[20.0, 0.0, 0.0]]), config)
    q_star = q_from_control_points(RAMP * np.array([3.0, 0.0, 0.0]))
    for warm_up, binds in ((binding, True), (far, False)):
        for q, v0, a0, g, corridor in hard_calls():
            warm = Projector(SPLINE, LIMITS, warm_start=True)
            warm.project(q_star, np.zeros(3), np.zeros(3), None, warm_up)
            assert warm._corridor_binds is binds
            cold = Projector(SPLINE, LIMITS, warm_start=False)
            a, b = warm.project(q, v0, a0, g, corridor), cold.project(q, v0, a0, g, corridor)
            assert a.status is b.status, (warm_up, a.status, b.status)
            assert_feasible(warm, a, q, v0, a0, g, corridor)
            if a.status is not PlanStatus.BRAKING:
                assert cost(a, q) == pytest.approx(cost(b, q), rel=1e-3, abs=1e-9)
            else:
                np.testing.assert_array_equal(a.q, b.q)  # the same least squares


def test_warm_corridor_problems_are_reused_not_rebuilt(monkeypatch):
    """Corridors of 1 to 24 planes in random order: one persistent problem per 4 planes, built
    once; no problem set up afresh per call."""
    projector = Projector(SPLINE, LIMITS, warm_start=True)
    built = []
    monkeypatch.setattr(projector, "_init_qp", lambda *a: pytest.fail("a fresh problem"))
    original = projection._CorridorQP.__init__

    def counting(self, *args):
        built.append(args[3])
        original(self, *args)

    monkeypatch.setattr(projection._CorridorQP, "__init__", counting)
    rng = np.random.default_rng(5)
    for n_planes in rng.permutation(np.tile(np.arange(1, 25), 3)):
        normals = rng.normal(size=(n_planes, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        corridor = Corridor(normals, rng.uniform(0.8, 4.0, n_planes), 0.3, True)
        q_star = q_from_control_points(RAMP * rng.normal(0, 3, 3))
        result = projector.project(q_star, rng.uniform(-1, 1, 3), np.zeros(3), rng.normal(size=30), corridor)
        assert result.status is not PlanStatus.BRAKING
    assert sorted(built) == [28 * k for k in range(1, 7)]  # 7 rows a plane, 4 planes a step


def test_slots_a_smaller_corridor_leaves_empty_do_not_constrain():
    """A corridor of 8 planes, then one of its first 5 (the same persistent problem): the second
    result is the cold one, and breaks a dropped plane, which a stale row would have kept."""
    rng = np.random.default_rng(9)
    theta = np.linspace(-0.6, 0.6, 8)
    normals = np.stack([np.cos(theta), np.sin(theta), np.zeros(8)], axis=1)
    reach = np.array([4.0, 4.0, 4.0, 4.0, 4.0, 1.4, 1.4, 1.4])
    wide = Corridor(normals, reach, 0.3, True)
    narrow = Corridor(normals[:5], reach[:5], 0.3, True)
    q_star = q_from_control_points(RAMP * np.array([3.0, 1.5, 0.0])) + rng.normal(0, 0.05, 30)
    v0 = np.array([1.0, 0.5, 0.0])
    warm = Projector(SPLINE, LIMITS, warm_start=True)
    cold = Projector(SPLINE, LIMITS, warm_start=False)
    for corridor in (wide, narrow, wide, narrow):
        a, b = (
            warm.project(q_star, v0, np.zeros(3), None, corridor),
            cold.project(q_star, v0, np.zeros(3), None, corridor),
        )
        assert a.status is b.status is PlanStatus.OK
        np.testing.assert_allclose(a.q, b.q, atol=1e-4)
    assert len(warm._corridor_qps) == 1
    assert wide.violation(control_points_from_q(a.q)[3:]).max() > 0.01


# ---- warm solutions with misplaced multipliers ----------------------------------------------------


def test_misplaced_multipliers():
    """z > 0 pushes on the upper bound, z < 0 on the lower one; either far from its bound is wrong."""
    c = np.eye(2)
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])

    def qp(x, z):
        return SimpleNamespace(results=SimpleNamespace(x=np.array(x), z=np.array(z)))

    check = projection._misplaced_multipliers
    assert not check(qp([1.0, 0.0], [0.5, 0.0]), (c, lo, hi))  # at its upper bound
    assert not check(qp([0.0, -1.0], [0.0, -0.5]), (c, lo, hi))  # at its lower bound
    assert not check(qp([0.0, 0.0], [1e-8, 0.0]), (c, lo, hi))  # negligible
    assert check(qp([0.0, -1.0], [0.0, 0.5]), (c, lo, hi))  # at the lower bound, pushing up
    assert check(qp([0.5, 0.0], [-0.1, 0.0]), (c, lo, hi))  # inside, pushing down


def test_warm_limits_and_learned_solves_match_cold_without_corridor(flights):
    """The same flights without their corridors: the warm limits-only and learned-row problems
    (warm-started from the previous call) give the cold optimum; proxsuite's warm solves stopped
    well above it on about half of these calls before the check on their multipliers."""
    warm, cold = {}, {}
    for pid, q_star, v0, a0, g, _ in all_calls(flights):
        w = warm.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=True))
        c = cold.setdefault(pid, Projector(SPLINE, LIMITS, warm_start=False))
        a, b = w.project(q_star, v0, a0, g), c.project(q_star, v0, a0, g)
        assert a.status is b.status
        assert_feasible(w, a, q_star, v0, a0, g, None)
        if a.status is PlanStatus.OK:
            assert cost(a, q_star) == pytest.approx(cost(b, q_star), rel=2e-3, abs=1e-9)
