"""The expert's QP (ProxQP): control points minimising jerk + goal_weight * |last point - local goal|^2
subject to the initial conditions (and rest at the end), the MINVO velocity / acceleration limits
(`agent.projection.limit_rows`) and the separating planes on the MINVO position vertices. The planes
change every replan, so each solve is a fresh dense problem (30 variables, tens to hundreds of rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

from agent.expert.config import ExpertConfig
from agent.expert.search import jerk_hessian, pinned_points
from agent.projection import Limits, initial_condition_constraints, limit_rows
from comms.trajectory import N_AXES, BSpline, control_points_from_q, per_axis_rows, q_from_control_points

_INF = 1e20


@dataclass(frozen=True)
class PlaneRows:
    """Planes on the own segments: segment index (P,), unit normal (P, 3), bound (P,) in the world
    frame, i.e. normal . v <= bound for each of the segment's 4 MINVO position vertices v."""

    segment: np.ndarray
    normal: np.ndarray
    bound: np.ndarray

    @property
    def size(self) -> int:
        return len(self.segment)


class PlaneQP:
    """Builds and solves the QP for one drone configuration; `solve` returns control points (10, 3)
    ego frame, or None when ProxQP does not report a solution that satisfies every row."""

    def __init__(self, spline: BSpline, limits: Limits, config: ExpertConfig) -> None:
        self.spline = spline
        self.config = config
        n = spline.n_control
        h_axis = config.jerk_weight * jerk_hessian(spline)
        h_axis[n - 1, n - 1] += config.goal_weight
        h_axis += 1e-9 * np.eye(n)  # strictly convex even where the cost ignores a point
        self._h = np.kron(np.eye(N_AXES), h_axis)
        self._scale = float(np.abs(self._h).max())
        c, bound = limit_rows(spline, limits)
        norms = np.linalg.norm(c, axis=1)
        self._c_limits, self._u_limits = c / norms[:, None], bound / norms
        self._c_limits_phys, self._u_limits_phys = c, bound
        self._minvo = spline.minvo_position_map()  # (S, 4, n)
        # Rest at the end: q[n-3] = q[n-2] = q[n-1] per axis.
        rows = []
        if config.stop_at_end:
            for i in (n - 3, n - 2):
                r = np.zeros(n)
                r[i], r[n - 1] = 1.0, -1.0
                rows.append(r)
        self._end_rows = per_axis_rows(np.array(rows)) if rows else np.zeros((0, N_AXES * n))
        self.last_iterations = 0

    def plane_matrix(self, planes: PlaneRows, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows G (4P, 30) and bounds h with G q <= h: the planes on the ego-frame MINVO vertices."""
        n = self.spline.n_control
        verts = self._minvo[planes.segment]  # (P, 4, n)
        g = np.einsum("pa,pvc->pvac", planes.normal, verts).reshape(-1, N_AXES * n)
        h = np.repeat(planes.bound - planes.normal @ np.asarray(position, float), 4)
        return g, h

    def solve(
        self,
        position: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        goal_local: np.ndarray,
        planes: PlaneRows,
        slack: float = 1e-3,
    ) -> np.ndarray | None:
        n = self.spline.n_control
        a_ic, b_ic = initial_condition_constraints(self.spline, v0, a0)
        a_eq = np.vstack([a_ic, self._end_rows])
        b_eq = np.concatenate([b_ic, np.zeros(len(self._end_rows))])
        eq_norms = np.linalg.norm(a_eq, axis=1)
        g_planes, h_planes = self.plane_matrix(planes, position)
        c = np.vstack([self._c_limits, g_planes])
        u = np.concatenate([self._u_limits, h_planes])
        l = np.concatenate([-self._u_limits, np.full(len(h_planes), -_INF)])
        lin = np.zeros(N_AXES * n)
        lin[np.arange(N_AXES) * n + n - 1] = -self.config.goal_weight * np.asarray(goal_local, float)
        qp = proxsuite.proxqp.dense.QP(N_AXES * n, len(a_eq), len(c))
        qp.settings.eps_abs = 1e-7
        qp.settings.eps_rel = 0.0
        # As agent/projection.py: the default primal infeasibility tolerance misreports feasible QPs.
        qp.settings.eps_primal_inf = 1e-9
        qp.settings.max_iter = 1000
        qp.settings.verbose = False
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS  # cold: fresh problem
        qp.init(
            self._h / self._scale,
            lin / self._scale,
            a_eq / eq_norms[:, None],
            b_eq / eq_norms,
            c,
            l,
            u,
        )
        qp.solve()
        self.last_iterations = int(qp.results.info.iter)
        if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            return None
        q = np.array(qp.results.x)
        if not np.isfinite(q.sum()):
            return None
        # Exact initial conditions and end at rest (the solver's tolerance would leave tiny jumps).
        cp = control_points_from_q(q)
        cp[:3] = pinned_points(self.spline, v0, a0)
        if self.config.stop_at_end:
            cp[n - 3 : n - 1] = cp[n - 1]
        q = q_from_control_points(cp)
        if (np.abs(self._c_limits_phys @ q) - self._u_limits_phys).max() > slack:
            return None
        if len(h_planes) and (g_planes @ q - h_planes).max() > slack:
            return None
        return cp
