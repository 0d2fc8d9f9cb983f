"""The expert's first guess (the role of MADER's octopus search): a sampled family of minimum-jerk
splines from the current state to end points all around, kept only if dynamically feasible and, segment
by segment, provably apart from every grown hull (agent/expert/hulls.py); the one ending closest to
the local goal wins. Vectorised over candidates; the QP (agent/expert/qp.py) then refines it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from agent.expert.config import ExpertConfig
from agent.expert.hulls import HullSet, axis_planes
from agent.projection import Limits
from comms.trajectory import N_AXES, BSpline

_TINY = 1e-12


def fibonacci_directions(n: int) -> np.ndarray:
    """n near-uniform unit vectors (golden-angle spiral): (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def jerk_hessian(spline: BSpline) -> np.ndarray:
    """(n, n) per-axis Hessian of the integral of squared jerk (jerk is constant per segment)."""
    jerk = spline.segment_power_maps(3)[:, 0, :]  # (S, n)
    return spline.segment_duration * jerk.T @ jerk


def pinned_points(spline: BSpline, v0: np.ndarray, a0: np.ndarray) -> np.ndarray:
    """(3, 3) first three control points (rows) fixing p(0) = 0, v(0) = v0, a(0) = a0 (ego frame):
    a clamped spline's initial conditions depend on them only."""
    rows = spline.initial_condition_rows()[:, :3]
    rhs = np.stack([np.zeros(N_AXES), np.asarray(v0, float), np.asarray(a0, float)])
    return np.linalg.solve(rows, rhs)


@functools.cache
def _family_map(horizon: float, n_control: int, stop_at_end: bool) -> np.ndarray:
    """(n, 4) per-axis map [q0, q1, q2, e] -> control points of the minimum-jerk spline with the first
    three pinned and the last at e (the last three at e when it ends at rest: zero velocity and
    acceleration at the end of a clamped spline)."""
    spline = BSpline(horizon, n_control)
    h = jerk_hessian(spline)
    n_end = 3 if stop_at_end else 1
    fixed = np.r_[0:3, n_control - n_end : n_control]
    free = np.setdiff1d(np.arange(n_control), fixed)
    # Which of [q0, q1, q2, e] each fixed control point is.
    x_of_fixed = np.zeros((len(fixed), 4))
    x_of_fixed[0, 0] = x_of_fixed[1, 1] = x_of_fixed[2, 2] = 1.0
    x_of_fixed[3:, 3] = 1.0
    out = np.zeros((n_control, 4))
    out[fixed] = x_of_fixed
    out[free] = -np.linalg.solve(h[np.ix_(free, free)], h[np.ix_(free, fixed)] @ x_of_fixed)
    return out


@dataclass(frozen=True)
class SearchResult:
    cp: np.ndarray | None  # (10, 3) ego frame, the best candidate (None: none is feasible and apart)
    n_candidates: int
    n_feasible: int  # within the velocity / acceleration limits
    n_free: int  # feasible and apart from every hull


def end_point_intervals(
    spline: BSpline, limits: Limits, family: np.ndarray, pins: np.ndarray, dirs: np.ndarray, slack: float
) -> tuple[np.ndarray, np.ndarray]:
    """For end points e = r d of the family (d unit, r >= 0), the interval [lo, hi] of r within which
    every MINVO velocity and acceleration vertex is within the limits: each vertex is affine in r, so
    each gives a bound. (D,) lo and hi; lo > hi where no r works."""
    rows, bound = [], []
    for vmap, lim in (
        (spline.minvo_velocity_map(), limits.v_max),
        (spline.minvo_acceleration_map(), limits.a_max),
    ):
        m = vmap.reshape(-1, spline.n_control)
        rows.append(m)
        bound.append(np.repeat(lim[None] + slack, len(m), axis=0))
    m = np.vstack(rows)  # (R, n)
    b = np.vstack(bound)  # (R, 3)
    base = m @ (family[:, :3] @ pins)  # (R, 3): the vertices at e = 0
    slope = m @ family[:, 3]  # (R,): their change per unit e, the same for every axis
    rate = slope[None, :, None] * dirs[:, None, :]  # (D, R, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(rate > 0, (b - base)[None] / rate, np.where(rate < 0, (-b - base)[None] / rate, np.inf))
        down = np.where(
            rate > 0, (-b - base)[None] / rate, np.where(rate < 0, (b - base)[None] / rate, -np.inf)
        )
    # Rows whose value does not move with r must already hold.
    stuck_bad = (np.abs(rate) < 1e-12) & (np.abs(base)[None] > b[None])
    hi = np.where(stuck_bad.any(axis=(1, 2)), -np.inf, up.min(axis=(1, 2)))
    lo = np.maximum(down.max(axis=(1, 2)), 0.0)
    return lo, hi


def candidate_end_points(
    spline: BSpline,
    limits: Limits,
    config: ExpertConfig,
    family: np.ndarray,
    pins: np.ndarray,
    goal_local: np.ndarray,
) -> np.ndarray:
    """End points (ego frame) of limit-feasible candidates: along the local goal's direction and
    `n_directions` directions all around, at `distances_m` clipped to the feasible interval of each
    direction, its far end included (the fastest progress), and the local goal itself."""
    goal_local = np.asarray(goal_local, float)
    dist = float(np.linalg.norm(goal_local))
    dirs = fibonacci_directions(config.n_directions)
    if dist > 1e-6:
        dirs = np.vstack([goal_local / dist, dirs])
    lo, hi = end_point_intervals(spline, limits, family, pins, dirs, config.limit_slack)
    radii = np.asarray(config.distances_m, float)
    r = np.concatenate(
        [np.clip(radii[None, :], lo[:, None], hi[:, None]), np.minimum(hi, radii[-1])[:, None]], 1
    )
    ok = (lo <= hi)[:, None] & np.isfinite(r)
    rows, _ = np.nonzero(ok)  # masked first: an unbounded interval's inf times a zero component is NaN
    ends = dirs[rows] * r[ok][:, None]
    ends = np.unique(np.round(ends, 6), axis=0)
    return np.vstack([goal_local[None], ends])


def minvo_world_vertices(spline: BSpline, cp: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """MINVO position vertices (..., S, 4, 3) of control points (..., 10, 3) shifted by origin."""
    return np.einsum("svc,...ca->...sva", spline.minvo_position_map(), cp) + origin


def within_limits(spline: BSpline, limits: Limits, cp: np.ndarray, slack: float) -> np.ndarray:
    """(...,) True where every MINVO velocity and acceleration vertex is within the per-axis limits."""
    vel = np.einsum("svc,...ca->...sva", spline.minvo_velocity_map(), cp)
    acc = np.einsum("svc,...ca->...sva", spline.minvo_acceleration_map(), cp)
    ok_v = (np.abs(vel) <= limits.v_max + slack).all(axis=(-3, -2, -1))
    ok_a = (np.abs(acc) <= limits.a_max + slack).all(axis=(-3, -2, -1))
    return ok_v & ok_a


def capsule_bounds(hulls: HullSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A capsule (segment a-b grown by r) containing each grown hull: (K, S, 3) a and b, (K, S) r.
    Cores of two points (cylinders) are their own segment; the others a ball around the centroid."""
    pts = hulls.points
    if pts.shape[2] >= 2:
        a, b = pts[:, :, 0], pts[:, :, -1]
        two = np.all(
            np.linalg.norm(pts - a[:, :, None], axis=-1) * np.linalg.norm(pts - b[:, :, None], axis=-1)
            < 1e-12,
            axis=-1,
        )
    else:
        a = b = pts[:, :, 0]
        two = np.ones(pts.shape[:2], bool)
    centre = pts.mean(axis=2)
    spread = np.linalg.norm(pts - centre[:, :, None], axis=-1).max(axis=-1)
    a = np.where(two[..., None], a, centre)
    b = np.where(two[..., None], b, centre)
    r = np.where(two, 0.0, spread) + hulls.radius
    return a, b, r


def apart(own: np.ndarray, hulls: HullSet) -> np.ndarray:
    """(N,) True where every segment of each candidate (own vertices (N, S, 4, 3), world frame) is
    proved apart from every hull: first a sound capsule-versus-ball bound, then the exact test along
    the axis of `axis_planes` for the pairs the bound leaves open (no LP here: too many pairs)."""
    n, s = own.shape[:2]
    if hulls.size == 0:
        return np.ones(n, bool)
    a, b, r = capsule_bounds(hulls)  # (K, S, ...)
    centre = own.mean(axis=2)  # (N, S, 3)
    spread = np.linalg.norm(own - centre[:, :, None], axis=-1).max(axis=-1)  # (N, S)
    ab = b - a
    x = centre[:, None] - a[None]  # (N, K, S, 3)
    t = np.clip(np.einsum("nksa,ksa->nks", x, ab) / np.maximum(np.einsum("ksa,ksa->ks", ab, ab), _TINY), 0, 1)
    dist = np.linalg.norm(x - t[..., None] * ab[None], axis=-1)
    if hulls.aabb.any():
        # Boxes (walls, floors) are far from balls: their exact distance (a clamp) instead.
        box_pts = hulls.points[hulls.aabb]  # (B, S, m, 3)
        lo, hi = box_pts.min(axis=2), box_pts.max(axis=2)
        c = centre[:, None]  # (N, 1, S, 3)
        dist[:, hulls.aabb] = np.linalg.norm(c - np.clip(c, lo[None], hi[None]), axis=-1)
        r = r.copy()
        r[hulls.aabb] = hulls.radius[hulls.aabb]
    open_pairs = dist < (r[None] + spread[:, None, :])  # (N, K, S)
    ok = np.ones(n, bool)
    idx_n, idx_k, idx_s = np.nonzero(open_pairs)
    if idx_n.size:
        planes = axis_planes(
            own[idx_n, idx_s], hulls.points[idx_k, idx_s], hulls.radius[idx_k, idx_s], hulls.aabb[idx_k]
        )
        bad = planes.gap < 0.0
        ok[np.unique(idx_n[bad])] = False
    return ok


def sample_search(
    spline: BSpline,
    limits: Limits,
    config: ExpertConfig,
    position: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    goal_local: np.ndarray,
    hulls: HullSet,
) -> SearchResult:
    """The best candidate: within the limits, apart from every hull, ending nearest the local goal
    (ties broken by jerk)."""
    family = _family_map(spline.horizon, spline.n_control, config.stop_at_end)
    pins = pinned_points(spline, v0, a0)  # (3, 3): rows q0, q1, q2
    ends = candidate_end_points(spline, limits, config, family, pins, goal_local)
    # cp[c, i, a] = family[i, :3] @ pins[:, a] + family[i, 3] * ends[c, a]
    cps = (family[:, :3] @ pins)[None] + family[None, :, 3:4] * ends[:, None, :]
    feasible = within_limits(spline, limits, cps, config.limit_slack)
    n_feasible = int(feasible.sum())
    if n_feasible == 0:
        return SearchResult(None, len(ends), 0, 0)
    cps, ends = cps[feasible], ends[feasible]
    own = minvo_world_vertices(spline, cps, position)
    reach = float(np.linalg.norm(own - position, axis=-1).max())
    near = hulls.within(position, reach)
    free = apart(own, near)
    if not free.any():
        return SearchResult(None, len(feasible), n_feasible, 0)
    h = jerk_hessian(spline)
    jerk = np.einsum("cia,ij,cja->c", cps, h, cps)
    cost = config.goal_weight * np.sum((ends - goal_local) ** 2, axis=1) + config.jerk_weight * jerk
    cost[~free] = np.inf
    best = int(np.argmin(cost))
    return SearchResult(cps[best].copy(), len(feasible), n_feasible, int(free.sum()))
