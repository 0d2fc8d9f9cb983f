"""Benchmark of warm mode's corridor projection against the code before its persistent corridor
problem: the same calls replayed, interleaved, through both, per projector.

`launch/bench.py projection-replay --calls FILE` replays a recording (a pickle with 'calls', a list
of (projector_id, q_star, v0, a0, g or None, corridor or None, Projection) in call order, as a
capture of `Projector.project` writes it); without --calls, seeded synthetic flights through
random forests. Prints the statuses' agreement, the worst objective ||q - q*||^2 difference, the
worst row violation, and the per-call time (p50, mean) of both with their ratio. Timings on a
shared machine are noisy: both run in the same loop, alternating which goes first.

`--solvers` replays the same calls instead through four warm projectors (ProxQP with the settings it
had before `tuned`, which sim time keeps; ProxQP with `tuned=True`, as real time builds it; DAQP's;
OSQP's below), their order rotating call by call, over several repeats: per call p50 and p90, their
ratios to DAQP's, the statuses against DAQP's (an exact active-set solution) and the worst cost
above its optimum.
`--shipped` records the calls first from the shipped model's in-process flight (16 drones, 60
ticks, real time's warm mode with ProxQP, as `launch/bench.py --only shipped` does); `--save FILE`
keeps that recording for `--calls`.

`LegacyProjector` below is a verbatim copy of agent/projection.py's solving code as of commit
d2463a6 (only the class renamed): the reference the bench and
tests/agent/test_projection_warm_corridor.py compare against. In sim time (`warm_start=False`,
`--cold`) the two hand proxsuite the same problems bit for bit, so their results agree up to
ProxQP's last bits (which vary with heap alignment, between two instances of either).
"""

from __future__ import annotations

import argparse
import logging
import pickle
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import osqp
import proxsuite
from scipy import sparse

from agent.corridor import Corridor, CorridorConfig, scan_corridor
from agent.projection import (
    _INF,
    CORRIDOR_RELAXATION,
    FEASIBILITY_SLACK,
    Limits,
    Projection,
    Projector,
    _AxisQP,
    _BrakingSolver,
    _check_vector,
    qp_constraints,
)
from agent.projection_daqp import _DAQP_INF, DAQPProjector
from comms.messages import PlanStatus
from comms.trajectory import (
    N_AXES,
    Q_SIZE,
    BSpline,
    control_points_from_q,
    q_from_control_points,
)

log = logging.getLogger(__name__)

# ---- verbatim copy of agent/projection.py (d2463a6) from _new_qp to _AxisQP; Projector renamed ------


def _new_qp(n: int, n_eq: int, n_in: int, eps_abs: float) -> proxsuite.proxqp.dense.QP:
    qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    # Feasible problems were reported infeasible with the default 1e-4 (about 1 in 16) and still with
    # 1e-6 (about 1 in 125 with far-off guesses, checked against an LP); 1e-9 gave no false report.
    qp.settings.eps_primal_inf = 1e-9
    qp.settings.max_iter = 200
    qp.settings.verbose = False
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
    return qp


def _solve(qp: proxsuite.proxqp.dense.QP) -> np.ndarray | None:
    """Solve warm when a previous result exists, cold otherwise; None unless solved."""
    guess = proxsuite.proxqp.InitialGuess
    solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    # proxsuite 0.8 segfaults when asked to warm start a freshly initialised problem, so the first
    # solve after init is cold (NO_INITIAL_GUESS, set by _new_qp).
    qp.solve()
    if qp.results.info.status != solved and qp.settings.initial_guess != guess.NO_INITIAL_GUESS:
        # Warm starts from a distant previous solution were seen reporting feasible problems as
        # primal infeasible (about 1 in 2 on random problems); only a cold solve may say so.
        qp.settings.initial_guess = guess.NO_INITIAL_GUESS
        qp.solve()
    qp.settings.initial_guess = guess.WARM_START_WITH_PREVIOUS_RESULT
    return np.array(qp.results.x) if qp.results.info.status == solved else None


class LegacyProjector:
    """Persistent ProxQP problems for eq. (1), solved in order of speed:

    1. the full 30-variable problem with the initial conditions as equalities, warm-started: only q*
       and b change per call, about 60 us on a 2-core x86-64 VM when the previous solution is close;
    2. if that fails (it was seen to misreport near-saturated problems as infeasible), the same
       problem with the pinned control points eliminated (the clamped spline's p(0), v(0), a(0)
       depend only on the first three control points of each axis), which separates by axis into
       three 7-variable QPs solved cold: slower, reliable;
    3. if even that is infeasible, a braking trajectory.
    The learned row g^T q <= 0 is added only when the limits-only optimum violates it (adding a
    constraint that the optimum already satisfies leaves it optimal); then a 30-variable problem with
    that row (its matrix changes with g) is solved, and dropped (status FALLBACK) if infeasible.
    Every accepted solution is checked against every row, and the pinned control points are set to
    their exact values, so p(0), v(0), a(0) never jump.

    `warm_start=False` solves every problem from a fresh initialisation (about 1 ms instead of 0.1):
    ProxQP's results vary in their last bits with heap alignment, and through warm starts such
    differences grow into different iterates, so sim-time runs, which must repeat exactly, use it.
    """

    def __init__(
        self, spline: BSpline, limits: Limits, eps_abs: float = 1e-6, warm_start: bool = True
    ) -> None:
        self.spline = spline
        self.limits = limits
        self.warm_start = warm_start
        self._eps_abs = eps_abs
        base = qp_constraints(spline, limits, np.zeros(N_AXES), np.zeros(N_AXES))
        # Unit-norm rows: the acceleration rows scale with 1/dt^2 and would otherwise dominate.
        self._eq_norms = np.linalg.norm(base.A, axis=1)
        self._a = base.A / self._eq_norms[:, None]
        c_norms = np.linalg.norm(base.C, axis=1)
        self._c_physical, self._bound_physical = base.C, base.u
        self._c = base.C / c_norms[:, None]
        self._bound = base.u / c_norms
        self._h = np.eye(Q_SIZE)
        self._limits_qp = self._init_qp(
            np.zeros(Q_SIZE), np.zeros(self._a.shape[0]), self._c, -self._bound, self._bound
        )
        self._learned_qp: proxsuite.proxqp.dense.QP | None = None

        pinned = np.zeros(Q_SIZE, dtype=bool)
        for axis in range(N_AXES):
            pinned[axis * spline.n_control : axis * spline.n_control + 3] = True
        self._pinned = np.flatnonzero(pinned)
        # Restricted to the pinned columns, A is square and triangular: q_pinned = A_p^-1 b.
        if np.abs(base.A[:, ~pinned]).max() > 1e-9:
            raise AssertionError("initial conditions must depend only on the first three control points")
        self._pin_solve = np.linalg.inv(base.A[:, self._pinned])
        self._axis_qps = [
            _AxisQP(self._c, self._bound, axis, spline.n_control, eps_abs) for axis in range(N_AXES)
        ]
        self._braking = _BrakingSolver(spline, self._pinned, np.flatnonzero(~pinned))
        self.last_iterations = 0

    def _pinned_values(self, v0: np.ndarray, a0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = np.zeros(3 * N_AXES)  # rows ordered (axis, [p, v, a])
        b[1::3], b[2::3] = v0, a0
        return b, self._pin_solve @ b

    def _accept(
        self,
        q: np.ndarray | None,
        q_pinned: np.ndarray,
        g: np.ndarray | None = None,
        corridor_rows: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray | None:
        """Snap the pinned control points to their exact values and check every row."""
        if q is None or not np.isfinite(q.sum()):
            return None
        q[self._pinned] = q_pinned
        if (np.abs(self._c_physical @ q) - self._bound_physical).max() > FEASIBILITY_SLACK:
            return None
        if g is not None and float(g @ q) > FEASIBILITY_SLACK * float(np.linalg.norm(g)):
            return None
        if corridor_rows is not None and (corridor_rows[0] @ q - corridor_rows[1]).max() > FEASIBILITY_SLACK:
            return None
        return q

    def corridor_rows(self, corridor: Corridor) -> tuple[np.ndarray, np.ndarray]:
        """Rows R, bounds u with R q <= u: every free control point inside every corridor plane
        (unit rows: each normal's three components on one control point's three axes)."""
        free = np.setdiff1d(np.arange(self.spline.n_control), np.arange(3))
        n_free, n = free.size, self.spline.n_control
        rows = np.zeros((corridor.n_planes, n_free, Q_SIZE))
        for axis in range(N_AXES):
            rows[:, np.arange(n_free), axis * n + free] = corridor.normals[:, axis, None]
        return rows.reshape(-1, Q_SIZE), np.repeat(corridor.offsets, n_free)

    def _solve_corridor(
        self,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        rows: tuple[np.ndarray, np.ndarray],
        g: np.ndarray | None,
    ) -> np.ndarray | None:
        """The limits, the corridor's rows and (if given) the learned row in one problem; its size
        changes with the corridor, so it is set up afresh (cold) every call."""
        c, lo, hi = [self._c, rows[0]], [-self._bound, np.full(rows[1].shape, -_INF)], [self._bound, rows[1]]
        if g is not None:
            c.append(g[None, :] / max(float(np.linalg.norm(g)), 1e-12))
            lo.append(np.array([-_INF]))
            hi.append(np.array([0.0]))
        qp = self._init_qp(-q_star, b / self._eq_norms, np.vstack(c), np.concatenate(lo), np.concatenate(hi))
        q = self._accept(_solve(qp), q_pinned, g, rows)
        self.last_iterations += int(qp.results.info.iter)
        return q

    def _init_qp(self, g: np.ndarray, b: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        qp = _new_qp(Q_SIZE, self._a.shape[0], c.shape[0], self._eps_abs)
        qp.init(self._h, g, self._a, b, c, lo, hi)
        return qp

    def _solve_limits(self, q_star: np.ndarray, b: np.ndarray, q_pinned: np.ndarray) -> np.ndarray | None:
        if self.warm_start:
            qp = self._limits_qp
            qp.update(g=-q_star, b=b / self._eq_norms)
        else:
            qp = self._init_qp(-q_star, b / self._eq_norms, self._c, -self._bound, self._bound)
        q = self._accept(_solve(qp), q_pinned)
        self.last_iterations = int(qp.results.info.iter)
        if q is not None:
            return q
        # Reliable path: eliminated, per-axis, cold.
        q = q_star.copy()
        q[self._pinned] = q_pinned
        for axis_qp in self._axis_qps:
            if not axis_qp.solve(q_star, q_pinned, q):
                return None
            self.last_iterations += axis_qp.iterations
        return self._accept(q, q_pinned)

    def _solve_learned(
        self, q_star: np.ndarray, b: np.ndarray, q_pinned: np.ndarray, g: np.ndarray
    ) -> np.ndarray | None:
        scale = max(float(np.linalg.norm(g)), 1e-12)
        c = np.vstack([self._c, g[None, :] / scale])
        qp = self._learned_qp
        if qp is not None and self.warm_start:
            qp.update(g=-q_star, b=b / self._eq_norms, C=c)
        else:
            lo, hi = np.append(-self._bound, -_INF), np.append(self._bound, 0.0)
            qp = self._learned_qp = self._init_qp(-q_star, b / self._eq_norms, c, lo, hi)
        q = self._accept(_solve(qp), q_pinned, g)
        self.last_iterations += int(qp.results.info.iter)
        return q

    def project(
        self,
        q_star: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        g: np.ndarray | None = None,
        corridor: Corridor | None = None,
    ) -> Projection:
        """Solve eq. (1). Never returns NaN and always keeps the initial conditions: if the problem with
        g is infeasible, the g row is dropped (status FALLBACK); if even the limits alone are
        infeasible, a braking trajectory from the current state is returned (status BRAKING).

        With a `corridor` (agent/corridor.py) every free control point must also stay inside it; the
        corridor outranks the learned row: if both cannot hold, g is dropped (FALLBACK); if the
        corridor cannot hold with the limits, the same planes with half the clearance, then a
        quarter, are tried (FALLBACK), and only then does the drone brake (BRAKING)."""
        q_star = _check_vector("q_star", q_star, Q_SIZE)
        v0 = _check_vector("v0", v0, N_AXES)
        a0 = _check_vector("a0", a0, N_AXES)
        if g is not None:
            g = _check_vector("g", g, Q_SIZE)
        b, q_pinned = self._pinned_values(v0, a0)

        q = self._solve_limits(q_star, b, q_pinned)
        if q is None:
            log.debug("QP with limits only infeasible (v0=%s, a0=%s); braking", v0, a0)
            return Projection(self._braking.solve(q_pinned), PlanStatus.BRAKING, self.last_iterations)
        if corridor is not None and corridor.n_planes > 0:
            return self._project_in_corridor(q, q_star, b, q_pinned, g, corridor)
        if g is None or float(g @ q) <= 0.0:
            return Projection(q, PlanStatus.OK, self.last_iterations)
        learned = self._solve_learned(q_star, b, q_pinned, g)
        if learned is not None:
            return Projection(learned, PlanStatus.OK, self.last_iterations)
        log.debug("QP with the learned row infeasible; dropping the row")
        return Projection(q, PlanStatus.FALLBACK, self.last_iterations)

    def _project_in_corridor(
        self,
        q_limits: np.ndarray,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        g: np.ndarray | None,
        corridor: Corridor,
    ) -> Projection:
        rows = self.corridor_rows(corridor)
        inside = float((rows[0] @ q_limits - rows[1]).max()) <= 0.0
        if inside and (g is None or float(g @ q_limits) <= 0.0):
            return Projection(q_limits, PlanStatus.OK, self.last_iterations)
        q = self._solve_corridor(q_star, b, q_pinned, rows, g)
        if q is not None:
            return Projection(q, PlanStatus.OK, self.last_iterations)
        if g is not None:
            q = self._solve_corridor(q_star, b, q_pinned, rows, None)
            if q is not None:
                return Projection(q, PlanStatus.FALLBACK, self.last_iterations)
        for fraction in CORRIDOR_RELAXATION:
            relaxed = self.corridor_rows(corridor.relaxed(corridor.clearance_m * fraction))
            q = self._solve_corridor(q_star, b, q_pinned, relaxed, None)
            if q is not None:
                return Projection(q, PlanStatus.FALLBACK, self.last_iterations)
        log.debug("QP inside the scan corridor infeasible; braking")
        return Projection(self._braking.solve(q_pinned), PlanStatus.BRAKING, self.last_iterations)


# _AxisQP and _BrakingSolver did not change: the legacy class uses agent/projection.py's.


# ---- end of the copy ------------------------------------------------------------------------------

REPLAN_DT = 1.0 / 15.0


def forest_points(rng: np.random.Generator, trunks: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Scan returns (ego frame) of vertical trunks (world x, y centres) seen from `position`: the
    near half of each trunk within 5 m."""
    clouds = []
    for cx, cy in trunks - position[:2]:
        if not 0.5 < np.hypot(cx, cy) < 5.0:
            continue
        theta = np.arctan2(-cy, -cx) + rng.uniform(-np.pi / 2, np.pi / 2, 60)
        z = rng.uniform(-2.0, 2.0, 60)
        clouds.append(np.stack([cx + 0.2 * np.cos(theta), cy + 0.2 * np.sin(theta), z], axis=1))
    return np.vstack(clouds) if clouds else np.zeros((0, 3))


def synthetic_calls(n_drones: int = 4, n_ticks: int = 150, seed: int = 0) -> list[tuple]:
    """Flights in the recording's format: each drone replans at 15 Hz through a random forest
    towards a goal (a new forest and goal every 30 ticks), with a random learned row on most
    ticks, flying its own sim-time (cold) projections, which are the recorded Projections."""
    spline = BSpline(1.0)
    limits = Limits([3.5] * 3, [20.0, 20.0, 9.6])
    config = CorridorConfig(clearance_m=0.3, share=0.5)
    ramp = np.linspace(0.0, 1.0, 10)[:, None]
    calls = []
    for drone in range(n_drones):
        rng = np.random.default_rng([seed, drone])
        projector = Projector(spline, limits, warm_start=False)
        position, v0, a0 = np.zeros(3), np.zeros(3), np.zeros(3)
        for tick in range(n_ticks):
            if tick % 30 == 0:
                goal = position + rng.normal(size=3) * np.array([4.0, 4.0, 0.5])
                trunks = position[:2] + rng.uniform(-5.0, 5.0, (int(rng.integers(4, 20)), 2))
            corridor = scan_corridor(forest_points(rng, trunks, position), config)
            aim = goal - position
            aim *= min(1.0, 4.0 / max(float(np.linalg.norm(aim)), 1e-9))
            q_star = q_from_control_points(ramp * aim[None, :]) + rng.normal(0, 0.2, Q_SIZE)
            g = rng.normal(size=Q_SIZE) if rng.uniform() < 0.8 else None
            out = projector.project(q_star, v0, a0, g, corridor)
            calls.append((drone, q_star, v0.copy(), a0.copy(), g, corridor, out))
            cp = control_points_from_q(out.q)
            position = position + spline.evaluate(cp, REPLAN_DT, 0)[0]
            v0, a0 = spline.evaluate(cp, REPLAN_DT, 1)[0], spline.evaluate(cp, REPLAN_DT, 2)[0]
    return calls


def worst_violation(
    projector: Projector, q: np.ndarray, g: np.ndarray | None, corridor: Corridor | None
) -> float:
    """The largest violation of a limit, of the corridor and of g (per |g|), in their units."""
    worst = float((np.abs(projector._c_physical @ q) - projector._bound_physical).max())
    if g is not None:
        worst = max(worst, float(g @ q) / float(np.linalg.norm(g)))
    if corridor is not None and corridor.n_planes > 0:
        rows = projector.corridor_rows(corridor)
        worst = max(worst, float((rows[0] @ q - rows[1]).max()))
    return worst


@contextmanager
def recorded_calls() -> Iterator[list[tuple]]:
    """Within the block, every Projector.project call (DAQP's projector aside) is appended to the list
    yielded, in the recording format above (projector ids numbered in order of first call)."""
    calls: list[tuple] = []
    ids: dict[int, int] = {}
    project = Projector.project

    def recording(self, q_star, v0, a0, g=None, corridor=None):  # noqa: ANN001, ANN202
        out = project(self, q_star, v0, a0, g, corridor)
        if type(self) is Projector:
            pid = ids.setdefault(id(self), len(ids))
            copies = [None if x is None else np.array(x, float) for x in (q_star, v0, a0, g)]
            calls.append((pid, *copies, corridor, out))
        return out

    Projector.project = recording
    try:
        yield calls
    finally:
        Projector.project = project


def compare(
    calls: list[tuple],
    spline: BSpline,
    limits: Limits,
    warm_start: bool = True,
    old: type = LegacyProjector,
    new: type = Projector,
) -> dict:
    """Replay `calls` through an `old` and a `new` projector (by default LegacyProjector and
    Projector) per projector id, interleaved; in warm mode also through a sim-time (cold) Projector,
    untimed, as the reference optimum."""
    makers = {"old": old, "new": new}
    projectors: dict[str, dict] = {name: {} for name in makers}
    times: dict[str, list[float]] = {name: [] for name in makers}
    statuses: dict[str, list[PlanStatus]] = {name: [] for name in makers}
    costs: dict[str, list[float]] = {name: [] for name in makers}
    violations: dict[str, list[float]] = {name: [] for name in makers}
    for k, (pid, q_star, v0, a0, g, corridor, _) in enumerate(calls):
        for name in ("old", "new") if k % 2 == 0 else ("new", "old"):
            projector = projectors[name].get(pid)
            if projector is None:
                projector = projectors[name][pid] = makers[name](spline, limits, warm_start=warm_start)
            start = time.perf_counter()
            result = projector.project(q_star, v0, a0, g, corridor)
            times[name].append(time.perf_counter() - start)
            statuses[name].append(result.status)
            costs[name].append(float(np.sum((result.q - q_star) ** 2)))
            ok = result.status is PlanStatus.OK
            # OK keeps every row; FALLBACK drops g (and may relax the corridor); BRAKING may break limits.
            if result.status is not PlanStatus.BRAKING:
                violations[name].append(
                    worst_violation(projector, result.q, g if ok else None, corridor if ok else None)
                )
    reference: dict = {}
    excess: dict[str, list[float]] = {"old": [], "new": []}
    if warm_start:
        for k, (pid, q_star, v0, a0, g, corridor, _) in enumerate(calls):
            projector = reference.get(pid)
            if projector is None:
                projector = reference[pid] = Projector(spline, limits, warm_start=False)
            result = projector.project(q_star, v0, a0, g, corridor)
            cost = float(np.sum((result.q - q_star) ** 2))
            for name in excess:
                if statuses[name][k] is PlanStatus.OK and result.status is PlanStatus.OK:
                    excess[name].append((costs[name][k] - cost) / max(cost, 1e-9))
    same = np.array([a is b for a, b in zip(statuses["old"], statuses["new"], strict=True)])
    ok = same & np.array([s is PlanStatus.OK for s in statuses["old"]])
    old_cost, new_cost = np.array(costs["old"]), np.array(costs["new"])
    relative = (new_cost - old_cost) / np.maximum(old_cost, 1e-9)
    return {
        "calls": len(calls),
        "projectors": len(projectors["new"]),
        "statuses_equal": int(same.sum()),
        "status_differences": [
            (int(k), statuses["old"][k].value, statuses["new"][k].value) for k in np.flatnonzero(~same)
        ],
        "status_counts": {
            name: {s.value: sum(x is s for x in statuses[name]) for s in PlanStatus if s in statuses[name]}
            for name in makers
        },
        "ok_cost_relative_max": float(relative[ok].max()) if ok.any() else 0.0,
        "ok_cost_relative_min": float(relative[ok].min()) if ok.any() else 0.0,
        "worst_violation": {name: max(v, default=0.0) for name, v in violations.items()},
        "times": {name: np.array(t) for name, t in times.items()},
        "excess_over_cold": {name: np.array(e) for name, e in excess.items()},
    }


class OSQPProjector(DAQPProjector):
    """DAQPProjector's problems, order of solves, acceptance checks and statuses with every solve
    done by OSQP (1.x; the projection section's settings: eps_abs 1e-6, eps_rel 0, no polishing),
    set up per solve since the rows change with the corridor and g: a reference for the bench only."""

    def _solve_qp(
        self, cost: np.ndarray, rows: np.ndarray, hi: np.ndarray, lo: np.ndarray, sense: np.ndarray
    ) -> tuple[np.ndarray | None, int]:
        solver = osqp.OSQP()
        solver.setup(
            P=sparse.eye(Q_SIZE, format="csc"),
            q=cost,
            A=sparse.csc_matrix(rows),
            l=np.where(lo <= -_DAQP_INF, -np.inf, lo),
            u=np.where(hi >= _DAQP_INF, np.inf, hi),
            eps_abs=1e-6,
            eps_rel=0.0,
            polishing=False,
            verbose=False,
        )
        result = solver.solve(raise_error=False)
        return (result.x.copy() if result.info.status == "solved" else None), int(result.info.iter)


# The projectors `--solvers` compares, by the name its table gives them.
SOLVER_PROJECTORS = {
    "ProxQP, untuned (before)": lambda spline, limits: Projector(spline, limits, warm_start=True),
    "ProxQP, tuned (after)": lambda spline, limits: Projector(spline, limits, warm_start=True, tuned=True),
    "DAQP": DAQPProjector,
    "OSQP": OSQPProjector,
}


def compare_solvers(calls: list[tuple], spline: BSpline, limits: Limits, repeats: int = 3) -> dict:
    """Replay `calls` through every projector of SOLVER_PROJECTORS (fresh ones each repeat, one per
    projector id; warm mode for ProxQP), the order of the four rotating call by call and repeat by
    repeat. Per solver: every call's time, and from the first repeat the statuses and costs, which
    are compared with DAQP's."""
    names = list(SOLVER_PROJECTORS)
    times: dict[str, list[float]] = {name: [] for name in names}
    statuses: dict[str, list[PlanStatus]] = {name: [] for name in names}
    costs: dict[str, list[float]] = {name: [] for name in names}
    for repeat in range(repeats):
        projectors: dict[str, dict] = {name: {} for name in names}
        for k, (pid, q_star, v0, a0, g, corridor, _) in enumerate(calls):
            shift = (k + repeat) % len(names)
            for name in names[shift:] + names[:shift]:
                projector = projectors[name].get(pid)
                if projector is None:
                    projector = projectors[name][pid] = SOLVER_PROJECTORS[name](spline, limits)
                start = time.perf_counter()
                result = projector.project(q_star, v0, a0, g, corridor)
                times[name].append(time.perf_counter() - start)
                if repeat == 0:
                    statuses[name].append(result.status)
                    costs[name].append(float(np.sum((result.q - q_star) ** 2)))
    out: dict = {"calls": len(calls), "repeats": repeats, "solvers": {}}
    exact = "DAQP"
    t_exact = np.array(times[exact])
    for name in names:
        t = np.array(times[name])
        same = [a is b for a, b in zip(statuses[name], statuses[exact], strict=True)]
        both_ok = [
            (c - e) / max(e, 1e-9)
            for a, b, c, e in zip(statuses[name], statuses[exact], costs[name], costs[exact], strict=True)
            if a is b is PlanStatus.OK
        ]
        out["solvers"][name] = {
            "p50_us": float(np.median(t) * 1e6),
            "p90_us": float(np.percentile(t, 90) * 1e6),
            "p50_over_daqp": float(np.median(t) / np.median(t_exact)),
            "p90_over_daqp": float(np.percentile(t, 90) / np.percentile(t_exact, 90)),
            "statuses_as_daqp": int(sum(same)),
            "cost_above_daqp_max": max(both_ok, default=0.0),
        }
    return out


def report_solvers(stats: dict) -> str:
    """`compare_solvers`'s figures as a markdown table."""
    lines = [
        f"{stats['calls']} calls x {stats['repeats']} repeats, per projection call",
        "",
        "| solver | p50 us | p90 us | p50 / DAQP | p90 / DAQP | status as DAQP | cost above DAQP, max |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in stats["solvers"].items():
        lines.append(
            f"| {name} | {s['p50_us']:.0f} | {s['p90_us']:.0f} | {s['p50_over_daqp']:.2f} |"
            f" {s['p90_over_daqp']:.2f} | {s['statuses_as_daqp']}/{stats['calls']} |"
            f" {s['cost_above_daqp_max']:+.1e} |"
        )
    return "\n".join(lines)


def shipped_calls() -> list[tuple]:
    """The projections of the shipped model's in-process flight in real time's warm mode with
    ProxQP (launch/benchmarks/plan.py bench_shipped_plan: 16 drones, 60 ticks, the guide on one
    tick in 2), in the recording format."""
    from launch.benchmarks.plan import bench_shipped_plan

    with recorded_calls() as calls:
        bench_shipped_plan(guide_every=2)
    return calls


def report(stats: dict) -> str:
    t_old, t_new = stats["times"]["old"], stats["times"]["new"]
    lines = [
        f"calls {stats['calls']} ({stats['projectors']} projectors); statuses equal {stats['statuses_equal']}"
        f" of {stats['calls']}; differences (call, old, new): {stats['status_differences']}",
        f"statuses old {stats['status_counts']['old']} new {stats['status_counts']['new']}",
        f"OK calls, (new - old) / old of ||q - q*||^2: max {stats['ok_cost_relative_max']:+.2e},"
        f" min {stats['ok_cost_relative_min']:+.2e}",
        *(
            f"OK calls, {name} against a cold solve, (warm - cold) / cold of ||q - q*||^2:"
            f" max {e.max():+.2e}, {int((e > 1e-3).sum())} of {e.size} above +1e-3"
            for name, e in stats["excess_over_cold"].items()
            if e.size
        ),
        f"worst row violation (limits m/s, m/s^2; corridor m; g per |g|):"
        f" old {stats['worst_violation']['old']:.1e}, new {stats['worst_violation']['new']:.1e}"
        f" (accepted up to {FEASIBILITY_SLACK:g})",
        f"per call: old p50 {np.median(t_old) * 1e6:.0f} us, mean {t_old.mean() * 1e6:.0f} us;"
        f" new p50 {np.median(t_new) * 1e6:.0f} us, mean {t_new.mean() * 1e6:.0f} us",
        f"ratio new/old: p50 {np.median(t_new) / np.median(t_old):.2f},"
        f" mean {t_new.mean() / t_old.mean():.2f}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="launch/bench.py projection-replay", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--calls", type=Path, help="a recording of Projector.project calls (pickle)")
    parser.add_argument(
        "--shipped", action="store_true", help="record the calls from the shipped model's in-process flight"
    )
    parser.add_argument("--save", type=Path, help="with --shipped: write the recording to this file")
    parser.add_argument(
        "--solvers", action="store_true", help="compare ProxQP (both settings), DAQP and OSQP on the calls"
    )
    parser.add_argument("--repeats", type=int, default=3, help="with --solvers: replays of the calls")
    parser.add_argument(
        "--scenario",
        default="scenarios/default.yaml",
        help="with --calls: the scenario whose spline and limits the recorded projectors had",
    )
    parser.add_argument("--cold", action="store_true", help="compare the sim-time path (warm_start=False)")
    parser.add_argument("--seed", type=int, default=0, help="without --calls: the synthetic flights' seed")
    parser.add_argument(
        "--daqp",
        action="store_true",
        help="compare today's ProxQP Projector (old) with DAQP's (new, agent/projection_daqp.py)",
    )
    args = parser.parse_args(argv)
    if args.calls is not None or args.shipped:
        from agent.planners.base import DroneConfig
        from world.scenarios import load_scenario

        if args.shipped:
            calls = shipped_calls()
            if args.save is not None:
                with open(args.save, "wb") as f:
                    pickle.dump({"calls": calls}, f)
        else:
            with open(args.calls, "rb") as f:
                calls = pickle.load(f)["calls"]
        config = DroneConfig.from_scenario(
            load_scenario("scenarios/default.yaml" if args.shipped else args.scenario)
        )
        spline, limits = config.spline, config.limits
    else:
        calls = synthetic_calls(seed=args.seed)
        spline, limits = BSpline(1.0), Limits([3.5] * 3, [20.0, 20.0, 9.6])
    if args.solvers:
        print(report_solvers(compare_solvers(calls, spline, limits, repeats=args.repeats)))
        return
    pair = {"old": Projector, "new": DAQPProjector} if args.daqp else {}
    print(report(compare(calls, spline, limits, warm_start=not args.cold, **pair)))
