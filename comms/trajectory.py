"""The trajectory a `traj` message carries, and its math (numpy only): what a drone's planner commits and
the world's tracker flies, so it stands on the floor both agent/ and world/ stand on.

A trajectory is a clamped uniform cubic B-spline with 10 control points per axis over [0, horizon]
(7 polynomial segments). Constraints are written on the per-segment MINVO vertices (Tordesillas &
How, 2022), the tightest simplex enclosing each segment; this module gives the linear maps from the
control points to those vertices, for position, velocity and acceleration.

Conventions (docs/INTERFACES.md): control points `cp` have shape (10, 3); the paper's q is the
axis-major flattening `q = cp.T.reshape(30)`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize

DEGREE = 3
N_CONTROL_POINTS = 10
N_SEGMENTS = N_CONTROL_POINTS - DEGREE  # 7
N_AXES = 3
Q_SIZE = N_CONTROL_POINTS * N_AXES  # 30


def q_from_control_points(cp: np.ndarray) -> np.ndarray:
    """(10, 3) control points -> axis-major q (30,)."""
    cp = np.asarray(cp, dtype=float)
    if cp.shape != (N_CONTROL_POINTS, N_AXES):
        raise ValueError(f"control points must have shape (10, 3), got {cp.shape}")
    return cp.T.reshape(Q_SIZE).copy()


def control_points_from_q(q: np.ndarray) -> np.ndarray:
    """Axis-major q (30,) -> (10, 3) control points."""
    q = np.asarray(q, dtype=float)
    if q.shape != (Q_SIZE,):
        raise ValueError(f"q must have shape (30,), got {q.shape}")
    return q.reshape(N_AXES, N_CONTROL_POINTS).T.copy()


# ---------------------------------------------------------------------------------------------
# MINVO basis
# ---------------------------------------------------------------------------------------------
# The MINVO basis of degree n is the non-negative partition of unity on [0, 1] whose coefficient
# matrix has the largest |det| (largest simplex volume in coefficient space, hence the smallest
# enclosing simplex of any curve). We derive it here from that definition instead of copying
# decimals, so the test against the published numbers is a real check. The published solutions
# have a known root structure (double roots inside the interval, simple roots at its ends), which
# reduces degree 2 to a one-parameter and degree 3 to a two-parameter search.


def _poly_from_roots(scale: float, roots: list[float]) -> np.ndarray:
    """Coefficients (descending powers) of scale * prod(u - r)."""
    return scale * np.poly(roots)


def _degree2_basis(r: float) -> np.ndarray:
    # l0 = a (u - r)^2, l1 = b u (1 - u), l2 = l0(1 - u); partition of unity forces b = 2a and
    # a (r^2 + (1 - r)^2) = 1.
    a = 1.0 / (r**2 + (1.0 - r) ** 2)
    l0 = _poly_from_roots(a, [r, r])
    l1 = np.array([-2.0 * a, 2.0 * a, 0.0])
    l2 = _poly_from_roots(a, [1.0 - r, 1.0 - r])
    return np.stack([l0, l1, l2])


def _degree3_basis(params: np.ndarray) -> np.ndarray:
    # l0 = a (1 - u)(u - r)^2, l1 = b u (u - s)^2, l2 = l1(1 - u), l3 = l0(1 - u). The sum is symmetric
    # about u = 1/2, so the partition of unity is two linear equations in (a, b): solve them.
    r, s = params

    def rows(a: float, b: float) -> np.ndarray:
        l0 = _poly_from_roots(-a, [1.0, r, r])
        l1 = _poly_from_roots(b, [0.0, s, s])
        l2 = _poly_from_roots(-b, [1.0, 1.0 - s, 1.0 - s])
        l3 = _poly_from_roots(a, [0.0, 1.0 - r, 1.0 - r])
        return np.stack([l0, l1, l2, l3])

    # The sum is linear in (a, b): sum(a, b) = a * S_a + b * S_b. Match [0, 0, 0, 1] in least squares
    # (the system is consistent by symmetry).
    s_a = rows(1.0, 0.0).sum(axis=0)
    s_b = rows(0.0, 1.0).sum(axis=0)
    ab, *_ = np.linalg.lstsq(np.stack([s_a, s_b], axis=1), np.array([0.0, 0.0, 0.0, 1.0]), rcond=None)
    return rows(float(ab[0]), float(ab[1]))


def _maximise_volume(basis: Callable[[np.ndarray], np.ndarray], x0: list[float]) -> np.ndarray:
    """Stationary point of log|det basis(x)| near x0, by root finding on its central-difference
    gradient (the maximum is smooth and interior, so this converges in a few steps to ~1e-9)."""

    def log_volume(x: np.ndarray) -> float:
        return float(np.log(abs(np.linalg.det(basis(x)))))

    def gradient(x: np.ndarray, h: float = 1e-6) -> np.ndarray:
        return np.array([(log_volume(x + h * e) - log_volume(x - h * e)) / (2 * h) for e in np.eye(len(x))])

    sol = optimize.root(gradient, np.asarray(x0, dtype=float), tol=1e-14)
    if not sol.success:
        raise RuntimeError(f"MINVO basis search did not converge: {sol.message}")
    return basis(sol.x)


@functools.cache
def minvo_basis(degree: int) -> np.ndarray:
    """MINVO basis on u in [0, 1]: A of shape (degree+1, degree+1), row i = coefficients of basis
    polynomial i in descending powers, so a segment is P(u) = V @ A @ [u^degree, ..., u, 1] for MINVO
    vertices V (3 x (degree+1)).
    """
    if degree == 1:
        return np.array([[-1.0, 1.0], [1.0, 0.0]])
    if degree == 2:
        return _maximise_volume(lambda x: _degree2_basis(float(x[0])), [0.8])
    if degree == 3:
        return _maximise_volume(_degree3_basis, [0.5, 0.9])
    raise ValueError(f"minvo_basis supports degrees 1, 2 and 3, got {degree}")


def monomials(u: np.ndarray, degree: int) -> np.ndarray:
    """[u^degree, ..., u, 1] for each u: shape (len(u), degree+1)."""
    u = np.atleast_1d(np.asarray(u, dtype=float))
    return u[:, None] ** np.arange(degree, -1, -1)[None, :]


# ---------------------------------------------------------------------------------------------
# Clamped uniform cubic B-spline
# ---------------------------------------------------------------------------------------------


def _cox_de_boor(knots: np.ndarray, i: int, k: int, t: float) -> float:
    """B-spline basis N_{i,k}(t) by the Cox-de Boor recursion (only used once to build tables)."""
    if k == 0:
        last = knots[i + 1] == knots[-1] and t == knots[-1]
        return 1.0 if (knots[i] <= t < knots[i + 1]) or (last and knots[i] < knots[i + 1]) else 0.0
    out = 0.0
    d1 = knots[i + k] - knots[i]
    if d1 > 0:
        out += (t - knots[i]) / d1 * _cox_de_boor(knots, i, k - 1, t)
    d2 = knots[i + k + 1] - knots[i + 1]
    if d2 > 0:
        out += (knots[i + k + 1] - t) / d2 * _cox_de_boor(knots, i + 1, k - 1, t)
    return out


@functools.cache
def _segment_power_maps(n_control: int) -> np.ndarray:
    """For each segment s, the (4, n_control) map from control points to that segment's polynomial
    coefficients in u in [0, 1] (descending powers), on a unit horizon's knot vector (the map does
    not depend on the horizon in u)."""
    n_seg = n_control - DEGREE
    knots = np.concatenate([np.zeros(DEGREE), np.linspace(0.0, 1.0, n_seg + 1), np.ones(DEGREE)])
    maps = np.zeros((n_seg, DEGREE + 1, n_control))
    u_samples = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    vandermonde_inv = np.linalg.inv(monomials(u_samples, DEGREE))
    for s in range(n_seg):
        t_samples = (s + u_samples) / n_seg
        # Sample the basis functions at the segment's ends exactly inside the segment.
        t_samples[-1] = np.nextafter(t_samples[-1], -np.inf) if s < n_seg - 1 else t_samples[-1]
        basis = np.array([[_cox_de_boor(knots, i, DEGREE, t) for i in range(n_control)] for t in t_samples])
        maps[s] = vandermonde_inv @ basis
    return maps


def _derivative_coefficients(degree: int) -> np.ndarray:
    """(degree, degree+1) matrix D with d/du of descending coefficients c equal to D @ c."""
    d = np.zeros((degree, degree + 1))
    for j in range(degree):
        d[j, j] = degree - j
    return d


@dataclass(frozen=True)
class BSpline:
    """Clamped uniform cubic B-spline with `n_control` control points per axis over [0, horizon] s."""

    horizon: float
    n_control: int = N_CONTROL_POINTS

    def __post_init__(self) -> None:
        if not (np.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"horizon must be a positive number of seconds, got {self.horizon}")
        if self.n_control < DEGREE + 1:
            raise ValueError(f"need at least {DEGREE + 1} control points, got {self.n_control}")

    @property
    def n_segments(self) -> int:
        return self.n_control - DEGREE

    @property
    def segment_duration(self) -> float:
        return self.horizon / self.n_segments

    @property
    def knots(self) -> np.ndarray:
        inner = np.linspace(0.0, self.horizon, self.n_segments + 1)
        return np.concatenate([np.zeros(DEGREE), inner, np.full(DEGREE, self.horizon)])

    @property
    def greville(self) -> np.ndarray:
        """Greville abscissae (n_control,) s: a B-spline reproduces a linear function f(t) exactly when
        its control points are f at these times (so v * greville is flight at constant velocity v)."""
        k = self.knots
        return np.array([k[i + 1 : i + DEGREE + 1].mean() for i in range(self.n_control)])

    def segment_power_maps(self, derivative: int = 0) -> np.ndarray:
        """(n_seg, degree+1-derivative, n_control): control points -> coefficients (descending powers
        of u in [0, 1]) of the `derivative`-th time derivative of each segment."""
        maps = _segment_power_maps(self.n_control)
        degree = DEGREE
        for _ in range(derivative):
            maps = np.einsum("ij,sjc->sic", _derivative_coefficients(degree), maps) / self.segment_duration
            degree -= 1
        return maps

    def evaluate(self, cp: np.ndarray, t: float | np.ndarray, derivative: int = 0) -> np.ndarray:
        """Position (derivative 0), velocity (1), acceleration (2) or jerk (3) at times t: (T, 3).
        Times outside [0, horizon] are clamped to it."""
        cp = np.asarray(cp, dtype=float)
        if cp.shape != (self.n_control, N_AXES):
            raise ValueError(f"control points must have shape ({self.n_control}, 3), got {cp.shape}")
        if not 0 <= derivative <= DEGREE:
            raise ValueError(f"derivative must be 0..{DEGREE}, got {derivative}")
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.horizon)
        x = t / self.segment_duration
        seg = np.minimum(x.astype(int), self.n_segments - 1)
        u = x - seg
        maps = self.segment_power_maps(derivative)  # (S, d+1, C)
        powers = monomials(u, DEGREE - derivative)  # (T, d+1)
        coeffs = maps[seg] @ cp  # (T, d+1, 3)
        return np.einsum("td,tda->ta", powers, coeffs)

    def initial_condition_rows(self) -> np.ndarray:
        """(3, n_control) rows mapping control points to p(0), v(0), a(0) (per axis)."""
        return np.stack([self.segment_power_maps(d)[0, -1] for d in range(3)])

    def _minvo_map(self, derivative: int) -> np.ndarray:
        degree = DEGREE - derivative
        # P(u) = V @ A @ m(u) and P(u) = C^T m(u) with C = power coefficients, so V^T = A^{-T} C.
        a_inv_t = np.linalg.inv(minvo_basis(degree)).T
        return np.einsum("vd,sdc->svc", a_inv_t, self.segment_power_maps(derivative))

    def minvo_position_map(self) -> np.ndarray:
        """(n_seg, 4, n_control): control points -> each segment's 4 MINVO position vertices."""
        return self._minvo_map(0)

    def minvo_velocity_map(self) -> np.ndarray:
        """(n_seg, 3, n_control): h_v, control points -> each segment's 3 MINVO velocity vertices."""
        return self._minvo_map(1)

    def minvo_acceleration_map(self) -> np.ndarray:
        """(n_seg, 2, n_control): h_a, control points -> each segment's 2 MINVO acceleration vertices
        (degree 1: the segment's end values)."""
        return self._minvo_map(2)

    def minvo_vertices(self, cp: np.ndarray, derivative: int = 0) -> np.ndarray:
        """(n_seg, degree+1-derivative, 3) MINVO vertices of each segment for control points cp."""
        return self._minvo_map(derivative) @ np.asarray(cp, dtype=float)


def per_axis_rows(rows: np.ndarray) -> np.ndarray:
    """Lift (R, n_control) rows acting on one axis to (3R, 3 n_control) rows acting on axis-major q,
    ordered axis by axis."""
    return np.kron(np.eye(N_AXES), rows)
