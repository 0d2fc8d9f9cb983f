"""The QP projection of eq. (1) of the paper, with ProxQP (proxsuite).

Closest q to a guess q* (both axis-major, ego frame) subject to the initial conditions
x0 = [0, v0, a0], |MINVO velocity vertices| <= v_max and |MINVO acceleration vertices| <= a_max
per axis, and optionally the learned collision row g^T q <= 0 and the scan corridor's planes. The
problems are built once and only their data change per call (warm mode). The learned planner and
the expert both use it; the differentiable training layer (agent/policy/qp_layer.py) builds on the
same `qp_constraints`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import proxsuite

from agent.corridor import Corridor
from comms.messages import PlanStatus
from comms.trajectory import N_AXES, Q_SIZE, BSpline, per_axis_rows

log = logging.getLogger(__name__)

# A solution is accepted only if every limit holds within this slack, in physical units (m/s, m/s^2),
# and g^T q <= this slack times |g|; ProxQP's eps_abs on the unit-norm rows is tighter.
FEASIBILITY_SLACK = 1e-3
_INF = 1e20
# When the scan corridor cannot hold with the limits (an obstacle came closer than the clearance
# faster than the drone can back off), the same planes are tried with these fractions of it.
CORRIDOR_RELAXATION = (0.5, 0.25)
# Warm mode keeps one corridor problem per size class: room for a multiple of this many planes.
CORRIDOR_PLANE_STEP = 4
# A corridor plane or the learned row counts as binding when the solution is within this of it
# (metres; the learned row: times |g|). Only the order of the solves in warm mode depends on it.
_BINDING_TOLERANCE = 1e-4
# A warm solution is retried cold when a multiplier above this pushes on a bound farther than the
# slack (unit rows) from the solution (`_misplaced_multipliers`). On recorded and random flights the
# largest such multiplier of a cold solve was 6e-8; those of the warm solves it caught, 1e-5 to 1.
_MULTIPLIER_TOLERANCE = 1e-6
_COMPLEMENTARITY_SLACK = 1e-3
# `tuned=True` (ProxQP in real time, `make_projector`): every problem on the PrimalDualLDLT backend, which
# proxsuite's Automatic choice takes only up to about 100 rows (so not for the corridor's 116 to 228),
# and the duality gap checked, which proxsuite 0.8 does not do by default: small primal and dual
# residuals alone let it stop away from the optimum (see `_solve`). Faster per call and closer to the
# optimum on recorded flights: the figures, their date, commit and CPU are in docs/benchmarks.md,
# "The projection's QP solvers".
_TUNED_BACKEND = proxsuite.proxqp.dense.DenseBackend.PrimalDualLDLT


@dataclass(frozen=True)
class Limits:
    """Per-axis absolute limits: velocity (m/s) and acceleration (m/s^2)."""

    v_max: np.ndarray
    a_max: np.ndarray

    def __post_init__(self) -> None:
        for name in ("v_max", "a_max"):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if value.size == 1:
                value = np.repeat(value, N_AXES)
            if value.shape != (N_AXES,) or not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise ValueError(f"Limits.{name} must be 3 positive finite numbers, got {value}")
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class QPConstraints:
    """Constraints of eq. (1) over axis-major q: A q = b and l <= C q <= u."""

    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    # Consecutive acceleration segments share their end values, so half of the degree-1 MINVO rows
    # are duplicates; dropping them changes nothing in the feasible set.
    _, keep = np.unique(np.round(rows, 9), axis=0, return_index=True)
    return rows[np.sort(keep)]


def limit_rows(spline: BSpline, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """Rows C (on axis-major q) and bounds u with -u <= C q <= u: the MINVO velocity vertices (h_v)
    then the MINVO acceleration vertices (h_a), axis by axis."""
    hv = spline.minvo_velocity_map().reshape(-1, spline.n_control)
    ha = _unique_rows(spline.minvo_acceleration_map().reshape(-1, spline.n_control))
    c = np.vstack([per_axis_rows(hv), per_axis_rows(ha)])
    bound = np.concatenate([np.repeat(limits.v_max, hv.shape[0]), np.repeat(limits.a_max, ha.shape[0])])
    return c, bound


def initial_condition_constraints(
    spline: BSpline, v0: np.ndarray, a0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Equalities A q = b pinning p(0) = 0, v(0) = v0, a(0) = a0; rows ordered (axis, [p, v, a])."""
    a = per_axis_rows(spline.initial_condition_rows())
    b = np.stack([np.zeros(N_AXES), np.asarray(v0, float), np.asarray(a0, float)], axis=1).reshape(-1)
    return a, b


def qp_constraints(spline: BSpline, limits: Limits, v0: np.ndarray, a0: np.ndarray) -> QPConstraints:
    """Every constraint of eq. (1) except the learned row."""
    a, b = initial_condition_constraints(spline, v0, a0)
    c, bound = limit_rows(spline, limits)
    return QPConstraints(A=a, b=b, C=c, l=-bound, u=bound)


@dataclass(frozen=True)
class Projection:
    q: np.ndarray  # (30,) axis-major, ego frame
    status: PlanStatus
    iterations: int = 0


def _check_vector(name: str, value: np.ndarray, size: int) -> np.ndarray:
    value = np.asarray(value, dtype=float).reshape(-1)
    if value.shape != (size,):
        raise ValueError(f"{name} must have {size} numbers, got shape {value.shape}")
    # One reduction instead of isfinite().all(): a NaN or inf anywhere makes the sum non-finite.
    if not np.isfinite(value.sum()):
        raise ValueError(f"{name} contains NaN or inf: {value}")
    return value


def _new_qp(n: int, n_eq: int, n_in: int, eps_abs: float, tuned: bool = False) -> proxsuite.proxqp.dense.QP:
    """A problem with the projection's settings; `tuned`: Projector's option of that name (the
    backend and the duality-gap check, _TUNED_BACKEND); without it the settings sim time has always
    had (the defaults' backend choice, no gap check)."""
    if tuned:
        dense = proxsuite.proxqp.dense
        qp = dense.QP(n, n_eq, n_in, False, dense.HessianType.Dense, _TUNED_BACKEND)
        qp.settings.check_duality_gap = True
        qp.settings.eps_duality_gap_abs = eps_abs
        qp.settings.eps_duality_gap_rel = 0.0
    else:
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


def _misplaced_multipliers(
    qp: proxsuite.proxqp.dense.QP, rows: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> bool:
    """Whether a solution's inequality multipliers push on a bound it is not at: some row with
    |z| > _MULTIPLIER_TOLERANCE whose bound on z's side (z > 0: upper) is more than
    _COMPLEMENTARITY_SLACK away. Such a point is no optimum (complementarity fails) even with
    small primal and dual residuals; `rows` is the problem's (C, l, u)."""
    c, lo, hi = rows
    z = qp.results.z
    cx = c @ qp.results.x
    upper = (z > _MULTIPLIER_TOLERANCE) & (hi - cx > _COMPLEMENTARITY_SLACK)
    lower = (z < -_MULTIPLIER_TOLERANCE) & (cx - lo > _COMPLEMENTARITY_SLACK)
    return bool(upper.any() or lower.any())


def _solve(
    qp: proxsuite.proxqp.dense.QP, rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
) -> np.ndarray | None:
    """Solve warm when a previous result exists, cold otherwise; None unless solved. `rows`, the
    problem's (C, l, u), lets a warm solution be checked (`_misplaced_multipliers`). A tuned
    problem's infeasibility report is checked (`_confirm_infeasible`)."""
    guess = proxsuite.proxqp.InitialGuess
    solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    infeasible = proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE
    # proxsuite 0.8 segfaults when asked to warm start a freshly initialised problem, so the first
    # solve after init is cold (NO_INITIAL_GUESS, set by _new_qp).
    qp.solve()
    if qp.settings.initial_guess != guess.NO_INITIAL_GUESS and (
        qp.results.info.status != solved or (rows is not None and _misplaced_multipliers(qp, rows))
    ):
        # Warm starts from a distant previous solution were seen reporting feasible problems as
        # primal infeasible (about 1 in 2 on random problems); only a cold solve may say so. They
        # were also seen stopping, reported solved with residuals below 1e-6, at points up to 50 %
        # above the optimum, their multipliers on rows far from their bounds (proxsuite 0.8 does
        # not check complementarity): about 1 in 3 limits-only solves of a recorded flight, most
        # of them close, but 1 call in 5 of it without the corridor ended 0.1 % to 40 % above the
        # optimum. A cold solve replaces those too.
        qp.settings.initial_guess = guess.NO_INITIAL_GUESS
        qp.solve()
    qp.settings.initial_guess = guess.WARM_START_WITH_PREVIOUS_RESULT
    if qp.results.info.status == solved:
        return np.array(qp.results.x)
    if qp.settings.check_duality_gap and qp.results.info.status == infeasible:
        return _confirm_infeasible(qp)
    return None


def _confirm_infeasible(qp: proxsuite.proxqp.dense.QP) -> np.ndarray | None:
    """A tuned problem's infeasibility report checked by the same problem on the PrimalLDLT backend,
    set up afresh: ProxQP misreports some feasible corridor problems as infeasible whatever the
    backend, PrimalDualLDLT on more of them than PrimalLDLT (docs/benchmarks.md, "The projection's
    QP solvers"). The check's iterations are not counted in the problem's results. Its solution or
    None."""
    dense, m = proxsuite.proxqp.dense, qp.model
    check = dense.QP(m.dim, m.n_eq, m.n_in, False, dense.HessianType.Dense, dense.DenseBackend.PrimalLDLT)
    for name in ("eps_abs", "eps_rel", "eps_primal_inf", "max_iter", "verbose", "check_duality_gap"):
        setattr(check.settings, name, getattr(qp.settings, name))
    check.settings.eps_duality_gap_abs = qp.settings.eps_duality_gap_abs
    check.settings.eps_duality_gap_rel = qp.settings.eps_duality_gap_rel
    check.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
    eq = (m.A, m.b) if m.n_eq else (None, None)
    check.init(m.H, m.g, *eq, m.C, m.l, m.u)
    check.solve()
    return (
        np.array(check.results.x)
        if check.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        else None
    )


class Projector:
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

    With a scan corridor the problem with the limits, the corridor's rows and g is solved when the
    limits-only optimum leaves the corridor or violates g (see `project` for the fallbacks). Warm,
    it is one of a few persistent problems with room for the corridor's rows (`_CorridorQP`),
    solved cold but without a fresh set-up; and when the corridor bound the previous call's
    solution, the limits-only solve is skipped (`_project_warm_in_corridor`).

    `warm_start=False` solves every problem from a fresh initialisation (about 1 ms instead of 0.1):
    ProxQP's results vary in their last bits with heap alignment, and through warm starts such
    differences grow into different iterates, so sim-time runs, which must repeat exactly, use it.

    `tuned=True` sets every problem on the PrimalDualLDLT backend with the duality gap checked
    (_TUNED_BACKEND): faster on the corridor problems and closer to the optimum, the same answers
    within the solver's tolerance but not the same bits. `make_projector` takes it where ProxQP
    serves real time (warm_start=True); the default keeps the settings sim time and the expert have
    always had.
    """

    def __init__(
        self,
        spline: BSpline,
        limits: Limits,
        eps_abs: float = 1e-6,
        warm_start: bool = True,
        tuned: bool = False,
    ) -> None:
        self.spline = spline
        self.limits = limits
        self.warm_start = warm_start
        self.tuned = tuned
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
        # Warm mode: the persistent corridor problems by their number of corridor rows, and whether
        # the corridor (or g) bound the last corridor call's solution (then the next call starts
        # with the full problem, `_project_warm_in_corridor`).
        self._corridor_qps: dict[int, _CorridorQP] = {}
        self._corridor_binds = False

        pinned = np.zeros(Q_SIZE, dtype=bool)
        for axis in range(N_AXES):
            pinned[axis * spline.n_control : axis * spline.n_control + 3] = True
        self._pinned = np.flatnonzero(pinned)
        # corridor_rows' columns: [axis, i] is free control point i's coordinate on that axis.
        free = np.arange(3, spline.n_control)
        self._corridor_cols = np.arange(N_AXES)[:, None] * spline.n_control + free
        # Restricted to the pinned columns, A is square and triangular: q_pinned = A_p^-1 b.
        if np.abs(base.A[:, ~pinned]).max() > 1e-9:
            raise AssertionError("initial conditions must depend only on the first three control points")
        self._pin_solve = np.linalg.inv(base.A[:, self._pinned])
        self._axis_qps = [
            _AxisQP(self._c, self._bound, axis, spline.n_control, eps_abs, tuned) for axis in range(N_AXES)
        ]
        self._braking = _BrakingSolver(spline, self._pinned, np.flatnonzero(~pinned))
        self.last_iterations = 0

    def _start_call(
        self, q_star: np.ndarray, v0: np.ndarray, a0: np.ndarray, g: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
        """A project call's checked inputs (ValueError naming a bad one): q*, g, the initial
        conditions' right-hand side b and the pinned control points; the iteration count reset."""
        q_star = _check_vector("q_star", q_star, Q_SIZE)
        v0 = _check_vector("v0", v0, N_AXES)
        a0 = _check_vector("a0", a0, N_AXES)
        if g is not None:
            g = _check_vector("g", g, Q_SIZE)
        self.last_iterations = 0
        return (q_star, g, *self._pinned_values(v0, a0))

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
        n_free = self._corridor_cols.shape[1]
        rows = np.zeros((corridor.n_planes, n_free, Q_SIZE))
        rows[:, np.arange(n_free), self._corridor_cols] = corridor.normals[:, :, None]
        return rows.reshape(-1, Q_SIZE), np.repeat(corridor.offsets, n_free)

    def _solve_corridor(
        self,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        rows: tuple[np.ndarray, np.ndarray],
        g: np.ndarray | None,
    ) -> np.ndarray | None:
        """The limits, the corridor's rows and (if given) the learned row in one problem. Its size
        changes with the corridor: with `warm_start=False` it is set up afresh (cold) every call;
        warm, a persistent problem with room for the corridor takes its rows (`_CorridorQP`)."""
        if self.warm_start:
            qp = self._warm_corridor_qp(rows[0].shape[0]).load(-q_star, b / self._eq_norms, rows, g)
        else:
            c, lo, hi = (
                [self._c, rows[0]],
                [-self._bound, np.full(rows[1].shape, -_INF)],
                [self._bound, rows[1]],
            )
            if g is not None:
                c.append(g[None, :] / max(float(np.linalg.norm(g)), 1e-12))
                lo.append(np.array([-_INF]))
                hi.append(np.array([0.0]))
            qp = self._init_qp(
                -q_star, b / self._eq_norms, np.vstack(c), np.concatenate(lo), np.concatenate(hi)
            )
        q = self._accept(_solve(qp), q_pinned, g, rows)
        self.last_iterations += int(qp.results.info.iter)
        return q

    def _warm_corridor_qp(self, n_rows: int) -> _CorridorQP:
        """The persistent problem for a corridor of `n_rows` rows: the one with room for the next
        multiple of CORRIDOR_PLANE_STEP planes, built when first needed (a corridor of the default
        24 planes at most makes at most 6)."""
        step = CORRIDOR_PLANE_STEP * (self.spline.n_control - 3)
        slots = max(1, -(-n_rows // step)) * step
        qp = self._corridor_qps.get(slots)
        if qp is None:
            qp = self._corridor_qps[slots] = _CorridorQP(
                self._a, self._c, self._bound, slots, self._eps_abs, self.tuned
            )
        return qp

    def _init_qp(self, g: np.ndarray, b: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        qp = _new_qp(Q_SIZE, self._a.shape[0], c.shape[0], self._eps_abs, self.tuned)
        qp.init(self._h, g, self._a, b, c, lo, hi)
        return qp

    def _solve_limits(self, q_star: np.ndarray, b: np.ndarray, q_pinned: np.ndarray) -> np.ndarray | None:
        if self.warm_start:
            qp = self._limits_qp
            qp.update(g=-q_star, b=b / self._eq_norms)
        else:
            qp = self._init_qp(-q_star, b / self._eq_norms, self._c, -self._bound, self._bound)
        q = self._accept(_solve(qp, (self._c, -self._bound, self._bound)), q_pinned)
        self.last_iterations += int(qp.results.info.iter)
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
        lo, hi = np.append(-self._bound, -_INF), np.append(self._bound, 0.0)
        qp = self._learned_qp
        if qp is not None and self.warm_start:
            qp.update(g=-q_star, b=b / self._eq_norms, C=c)
        else:
            qp = self._learned_qp = self._init_qp(-q_star, b / self._eq_norms, c, lo, hi)
        q = self._accept(_solve(qp, (c, lo, hi)), q_pinned, g)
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
        q_star, g, b, q_pinned = self._start_call(q_star, v0, a0, g)
        if self.warm_start and self._corridor_binds and corridor is not None and corridor.n_planes > 0:
            return self._project_warm_in_corridor(q_star, b, q_pinned, g, corridor)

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

    def _project_warm_in_corridor(
        self,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        g: np.ndarray | None,
        corridor: Corridor,
    ) -> Projection:
        """Warm mode, when the corridor (or g) bound the last corridor call's solution: the full
        problem first, skipping the limits-only solve, whose optimum would most likely be outside
        (adding constraints that the limits-only optimum satisfies leaves it optimal, so both orders
        give the same optimum). If the full problem fails, the usual sequence takes over (without
        solving it again), so the statuses are those of `_project_in_corridor`."""
        rows = self.corridor_rows(corridor)
        q = self._solve_corridor(q_star, b, q_pinned, rows, g)
        if q is not None:
            near = (rows[0] @ q - rows[1]).max() > -_BINDING_TOLERANCE
            self._corridor_binds = bool(near) or (
                g is not None and float(g @ q) > -_BINDING_TOLERANCE * float(np.linalg.norm(g))
            )
            return Projection(q, PlanStatus.OK, self.last_iterations)
        q_limits = self._solve_limits(q_star, b, q_pinned)
        if q_limits is None:
            log.debug("QP with limits only infeasible; braking")
            return Projection(self._braking.solve(q_pinned), PlanStatus.BRAKING, self.last_iterations)
        return self._project_in_corridor(q_limits, q_star, b, q_pinned, g, corridor, rows)

    def _project_in_corridor(
        self,
        q_limits: np.ndarray,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        g: np.ndarray | None,
        corridor: Corridor,
        tried: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Projection:
        """`tried`: the corridor's rows when the full problem with them already failed this call."""
        rows = self.corridor_rows(corridor) if tried is None else tried
        inside = float((rows[0] @ q_limits - rows[1]).max()) <= 0.0
        binds = not (inside and (g is None or float(g @ q_limits) <= 0.0))
        self._corridor_binds = binds
        if not binds:
            return Projection(q_limits, PlanStatus.OK, self.last_iterations)
        if tried is None:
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


class _CorridorQP:
    """Warm mode's persistent corridor problem with room for `slots` corridor rows: the limits rows,
    then the slots, then one slot for the learned row; a slot not used by this call's corridor (or
    without g) is a zero row with the bounds +-_INF, which never binds (0 is always inside).

    proxsuite clips bounds beyond +-1e20 to +-1e20 when it sets a problem up, but not when a cold
    retry reloads it (dense solve, "dirty" path), so the bounds are _INF itself, never np.inf. A zero
    row gets the unit scale from the Ruiz equilibration (it skips rows of norm 0).

    Every solve is cold (NO_INITIAL_GUESS, set before `update` so that it resets the previous
    iterates and proximal parameters): on the recorded flights, warm starts from the previous
    tick's corridor solution (another corridor, another ego frame) took more iterations than cold
    solves (22 against 14 on average) and several times stopped, reported solved, well above the
    optimum. What this saves over a fresh problem is the set-up: the allocation and, above all,
    the Ruiz equilibration (most of the ~0.5 ms `init`): it is computed once, at construction, on
    the limits rows alone (the slots zero), and kept (`update_preconditioner=False`); any positive
    diagonal scaling is valid, and the corridor's rows are unit rows like the limits'."""

    def __init__(
        self, a: np.ndarray, c: np.ndarray, bound: np.ndarray, slots: int, eps_abs: float, tuned: bool = False
    ) -> None:
        self._n_limits, self._used = c.shape[0], 0
        n_in = c.shape[0] + slots + 1
        self._c = np.zeros((n_in, Q_SIZE))
        self._c[: c.shape[0]] = c
        lo = np.full(n_in, -_INF)
        lo[: c.shape[0]] = -bound
        self._hi = np.full(n_in, _INF)
        self._hi[: c.shape[0]] = bound
        self.qp = _new_qp(Q_SIZE, a.shape[0], n_in, eps_abs, tuned)
        self.qp.init(np.eye(Q_SIZE), np.zeros(Q_SIZE), a, np.zeros(a.shape[0]), self._c, lo, self._hi)

    def load(
        self, cost: np.ndarray, b: np.ndarray, rows: tuple[np.ndarray, np.ndarray], g: np.ndarray | None
    ) -> proxsuite.proxqp.dense.QP:
        """Set this call's linear cost, equality right-hand side (both scaled as the problem's rows),
        corridor rows and learned row; the problem is then ready for a cold `_solve`."""
        start, n_rows = self._n_limits, rows[0].shape[0]
        c, hi = self._c, self._hi
        c[start : start + n_rows] = rows[0]
        hi[start : start + n_rows] = rows[1]
        if self._used > n_rows:  # slots the previous corridor used and this one leaves empty
            c[start + n_rows : start + self._used] = 0.0
            hi[start + n_rows : start + self._used] = _INF
        self._used = n_rows
        if g is not None:
            c[-1] = g / max(float(np.linalg.norm(g)), 1e-12)
            hi[-1] = 0.0
        else:
            c[-1] = 0.0
            hi[-1] = _INF
        self.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.qp.update(g=cost, b=b, C=c, u=hi, update_preconditioner=False)
        return self.qp


class _AxisQP:
    """One axis of the limits-only problem with that axis's pinned control points eliminated:
    7 variables, the axis's velocity and acceleration rows, bounds shifted by the pinned points."""

    def __init__(
        self, c: np.ndarray, bound: np.ndarray, axis: int, n_control: int, eps_abs: float, tuned: bool = False
    ) -> None:
        cols = np.arange(axis * n_control, (axis + 1) * n_control)
        self._rows = np.flatnonzero(np.abs(c[:, cols]).sum(axis=1) > 0)
        self._pinned_cols, self._free_cols = cols[:3], cols[3:]
        self._c_pinned = c[np.ix_(self._rows, self._pinned_cols)]
        self._c_free = np.ascontiguousarray(c[np.ix_(self._rows, self._free_cols)])
        self._bound = bound[self._rows]
        self._eps_abs = eps_abs
        self._tuned = tuned
        self.iterations = 0

    def solve(self, q_star: np.ndarray, q_pinned_all: np.ndarray, out: np.ndarray) -> bool:
        """Write this axis's free control points into `out` (axis-major q); False if infeasible."""
        shift = self._c_pinned @ out[self._pinned_cols]
        qp = _new_qp(self._free_cols.size, 0, self._rows.size, self._eps_abs, self._tuned)
        qp.init(
            np.eye(self._free_cols.size),
            -q_star[self._free_cols],
            None,
            None,
            self._c_free,
            -self._bound - shift,
            self._bound - shift,
        )
        x = _solve(qp)
        self.iterations = int(qp.results.info.iter)
        if x is None:
            return False
        out[self._free_cols] = x
        return True


class _BrakingSolver:
    """Braking trajectory: the pinned control points keep p(0) = 0, v(0), a(0) exactly; the free ones
    minimise the squared MINVO velocity and acceleration vertices, so the drone slows down smoothly.
    A linear least squares, so it exists for every finite v0, a0 (it may exceed the limits: the
    status says so)."""

    def __init__(self, spline: BSpline, pinned: np.ndarray, free: np.ndarray) -> None:
        vel = per_axis_rows(spline.minvo_velocity_map().reshape(-1, spline.n_control))
        acc = per_axis_rows(spline.minvo_acceleration_map().reshape(-1, spline.n_control))
        rows = np.vstack([vel, spline.segment_duration * acc])
        self._pinned, self._free = pinned, free
        self._free_rows, self._pinned_rows = rows[:, free], rows[:, pinned]
        self._solver = np.linalg.pinv(self._free_rows)

    def solve(self, q_pinned: np.ndarray) -> np.ndarray:
        q = np.empty(Q_SIZE)
        q[self._pinned] = q_pinned
        q[self._free] = -self._solver @ (self._pinned_rows @ q_pinned)
        return q
