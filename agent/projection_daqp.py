"""Eq. (1)'s projection solved by DAQP (a dual active-set QP solver, Arnström et al., IEEE TAC 2022)
instead of ProxQP: the same problem, rows, acceptance checks, fallbacks and statuses as
agent/projection.py's Projector, at a fraction of the CPU.

Why a second solver: real time on shared cores. The problem is small and dense (30
variables, 9 equalities, 87 limit rows, 7 rows per corridor plane, the learned row) with an
identity Hessian, the case active-set methods are made for. Replaying the 960 projections of the
shipped model's in-process flight (`python launch/bench.py --only shipped`, "projection_replay"):
ProxQP's warm projector 936 us p50, this one 140 us (6.7x), the same statuses on every call, costs
within 2e-4 of each other, the worst row violation 7e-12 here against ProxQP's 3e-4 (it stops at
eps_abs 1e-6 on unit rows). An active-set solution satisfies its rows to rounding; on 1600 calls
quadprog, a third solver, agreed with DAQP to 1e-15. Also unlike ProxQP, a solve depends only on
its inputs (no state between calls, no warm start to misjudge), so the same call gives the same
bits in real time and in sim time. `launch/bench.py projection-replay --daqp` compares the two on
seeded synthetic flights.

ProxQP stays the project's QP of record: it is the default everywhere
(sim time, evaluate.py, the expert, training) but for the learned planner in real time (swarm.py
REAL_TIME_QP) and a run that asks for DAQP (`make_planner(..., qp="daqp")`, `--qp daqp`).
"""

from __future__ import annotations

import daqp
import numpy as np

from agent.corridor import Corridor
from agent.projection import (
    CORRIDOR_RELAXATION,
    Limits,
    Projection,
    Projector,
)
from comms.messages import PlanStatus
from comms.trajectory import Q_SIZE, BSpline

# DAQP's exit flags (daqp's documentation, "Exit flags"): 1 optimal, 2 optimal with soft constraints
# relaxed (none here); negative: primal infeasible (-1), cycling (-2), unbounded (-3), iteration
# limit (-4), non-convex (-5), overdetermined initial working set (-6).
_OPTIMAL = (1, 2)
_EQUALITY = 5  # daqp's `sense` flag of an equality row
# DAQP's own infinity (DAQP_INF): a bound at or beyond it is absent.
_DAQP_INF = 1e30
QP_SOLVERS = ("proxqp", "daqp")


class DAQPProjector(Projector):
    """Projector's problem and contract (see its `project`) with every solve done by DAQP, which is
    exact and stateless: the full problem (limits, corridor, g) is solved first; if it is infeasible,
    the same order of fallbacks as ProxQP's path (g dropped, then the corridor's clearance halved
    and quartered: FALLBACK; limits alone infeasible: BRAKING). Projector's rows (unit-norm), its
    acceptance check of every row and its braking solver are reused; its ProxQP problems are not.
    `warm_start` is accepted for the same signature and has no effect (nothing is kept)."""

    def __init__(
        self, spline: BSpline, limits: Limits, eps_abs: float = 1e-6, warm_start: bool = True
    ) -> None:
        super().__init__(spline, limits, eps_abs, warm_start=False)
        self._hessian = np.eye(Q_SIZE)
        n_eq = self._a.shape[0]
        # The rows every problem starts with: the initial conditions (equalities) then the limits.
        self._base = np.vstack([self._a, self._c])
        self._base_lo = np.concatenate([np.zeros(n_eq), -self._bound])
        self._base_hi = np.concatenate([np.zeros(n_eq), self._bound])
        self._n_eq = n_eq

    def _solve(
        self,
        q_star: np.ndarray,
        b: np.ndarray,
        q_pinned: np.ndarray,
        rows: tuple[np.ndarray, np.ndarray] | None,
        g: np.ndarray | None,
    ) -> np.ndarray | None:
        """min ||q - q*||^2 under the initial conditions, the limits, `rows` (R q <= u) and g^T q <= 0;
        the accepted solution or None (infeasible, or failing Projector's row check)."""
        c, lo, hi = [self._base], [self._base_lo], [self._base_hi]
        if rows is not None:
            c.append(rows[0])
            lo.append(np.full(rows[1].shape, -_DAQP_INF))
            hi.append(rows[1])
        if g is not None:
            c.append(g[None, :] / max(float(np.linalg.norm(g)), 1e-12))
            lo.append(np.array([-_DAQP_INF]))
            hi.append(np.array([0.0]))
        lo, hi = np.concatenate(lo), np.concatenate(hi)
        lo[: self._n_eq] = hi[: self._n_eq] = b / self._eq_norms
        sense = np.zeros(len(hi), dtype=np.intc)
        sense[: self._n_eq] = _EQUALITY
        x, iterations = self._solve_qp(-q_star, np.vstack(c), hi, lo, sense)
        self.last_iterations += iterations
        if x is None:
            return None
        return self._accept(np.array(x, dtype=float), q_pinned, g, rows)

    def _solve_qp(
        self, cost: np.ndarray, rows: np.ndarray, hi: np.ndarray, lo: np.ndarray, sense: np.ndarray
    ) -> tuple[np.ndarray | None, int]:
        """min 1/2 q^T q + cost^T q subject to lo <= rows q <= hi (sense: DAQP's row flags, the
        equalities marked): the solution (None unless optimal) and the iterations."""
        x, _, flag, info = daqp.solve(self._hessian, cost, rows, hi, lo, sense)
        return (x if flag in _OPTIMAL else None), int(info["iterations"])

    def project(
        self,
        q_star: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        g: np.ndarray | None = None,
        corridor: Corridor | None = None,
    ) -> Projection:
        """Projector.project's contract (the same statuses and fallbacks), solved by DAQP."""
        q_star, g, b, q_pinned = self._start_call(q_star, v0, a0, g)
        rows = self.corridor_rows(corridor) if corridor is not None and corridor.n_planes > 0 else None
        q = self._solve(q_star, b, q_pinned, rows, g)
        if q is not None:
            return Projection(q, PlanStatus.OK, self.last_iterations)
        if g is not None:  # the corridor (if any) outranks the learned row
            q = self._solve(q_star, b, q_pinned, rows, None)
            if q is not None:
                return Projection(q, PlanStatus.FALLBACK, self.last_iterations)
        if rows is not None:
            for fraction in CORRIDOR_RELAXATION:
                relaxed = self.corridor_rows(corridor.relaxed(corridor.clearance_m * fraction))
                q = self._solve(q_star, b, q_pinned, relaxed, None)
                if q is not None:
                    return Projection(q, PlanStatus.FALLBACK, self.last_iterations)
        return Projection(self._braking.solve(q_pinned), PlanStatus.BRAKING, self.last_iterations)


def make_projector(solver: str, spline: BSpline, limits: Limits, warm_start: bool = True) -> Projector:
    """The projection by QP solver name ("proxqp": agent/projection.py, "daqp": this module). ProxQP
    in real time (warm_start=True) gets Projector's `tuned` settings; in sim time the settings it
    has always had, so sim-time runs keep their bits."""
    if solver == "proxqp":
        return Projector(spline, limits, warm_start=warm_start, tuned=warm_start)
    if solver == "daqp":
        return DAQPProjector(spline, limits, warm_start=warm_start)
    raise ValueError(f"unknown QP solver {solver!r}; valid: {', '.join(QP_SOLVERS)}")
