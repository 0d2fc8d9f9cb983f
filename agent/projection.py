"""The QP projection of eq. (1) of the paper, with ProxQP (proxsuite).

Closest q to a guess q* (both axis-major, ego frame) subject to the initial conditions
x0 = [0, v0, a0], |MINVO velocity vertices| <= v_max and |MINVO acceleration vertices| <= a_max
per axis, and optionally the learned collision row g^T q <= 0. The problem is built once and only
its vectors change per call (warm start). The learned planner and the expert both use it; the
differentiable training layer (agent/policy/qp_layer.py) builds on the same `qp_constraints`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import proxsuite

from agent.corridor import Corridor
from agent.trajectory import N_AXES, Q_SIZE, BSpline, per_axis_rows
from comms.messages import PlanStatus

log = logging.getLogger(__name__)

# A solution is accepted only if every limit holds within this slack, in physical units (m/s, m/s^2),
# and g^T q <= this slack times |g|; ProxQP's eps_abs on the unit-norm rows is tighter.
FEASIBILITY_SLACK = 1e-3
_INF = 1e20
# When the scan corridor cannot hold with the limits (an obstacle came closer than the clearance
# faster than the drone can back off), the same planes are tried with these fractions of it.
CORRIDOR_RELAXATION = (0.5, 0.25)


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


class Projector:
    """Persistent ProxQP problems for eq. (1), solved in order of speed:

    1. the full 30-variable problem with the initial conditions as equalities, warm-started: only q*
       and b change per call, about 60 us on this machine's class when the previous solution is close;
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


class _AxisQP:
    """One axis of the limits-only problem with that axis's pinned control points eliminated:
    7 variables, the axis's velocity and acceleration rows, bounds shifted by the pinned points."""

    def __init__(self, c: np.ndarray, bound: np.ndarray, axis: int, n_control: int, eps_abs: float) -> None:
        cols = np.arange(axis * n_control, (axis + 1) * n_control)
        self._rows = np.flatnonzero(np.abs(c[:, cols]).sum(axis=1) > 0)
        self._pinned_cols, self._free_cols = cols[:3], cols[3:]
        self._c_pinned = c[np.ix_(self._rows, self._pinned_cols)]
        self._c_free = np.ascontiguousarray(c[np.ix_(self._rows, self._free_cols)])
        self._bound = bound[self._rows]
        self._eps_abs = eps_abs
        self.iterations = 0

    def solve(self, q_star: np.ndarray, q_pinned_all: np.ndarray, out: np.ndarray) -> bool:
        """Write this axis's free control points into `out` (axis-major q); False if infeasible."""
        shift = self._c_pinned @ out[self._pinned_cols]
        qp = _new_qp(self._free_cols.size, 0, self._rows.size, self._eps_abs)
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
