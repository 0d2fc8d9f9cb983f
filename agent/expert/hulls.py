"""Outer polyhedra and separating planes of the MADER-style expert (numpy + scipy's HiGHS LP).

Everything the expert must avoid is, per segment interval of its own trajectory, a `core` point set
grown by a ball: hull(points) + ball(radius). Obstacles (shape cores from the privileged obstacles
message, moving ones swept over the interval), and other drones' committed trajectories (the MINVO
vertices of the part flown during the interval) take that one form; the drone's own segment is the
hull of its 4 MINVO position vertices. A plane n.x <= b with n unit separates the two with the margin
when every own vertex satisfies it and b = min_j n.p_j - radius. MINVO maps come from comms/trajectory.py.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from comms.messages import MotionColumn, MotionKind, ObstacleShape
from comms.obstacle_geometry import trefoil_offset
from comms.trajectory import BSpline, minvo_basis, monomials

_TINY = 1e-12


# ---------------------------------------------------------------------------------------------
# The sets to avoid
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HullSet:
    """K sets to avoid, each over the S segment intervals of the own trajectory (world frame):
    `points` (K, S, m, 3) core points (padded by repeating the last one), `radius` (K, S) the ball
    grown around their hull, `aabb` (K,) True for axis-aligned boxes (their nearest point is a clamp,
    not a polyline's), `labels` ('obstacle:<k>' / 'agent:<j>')."""

    points: np.ndarray
    radius: np.ndarray
    aabb: np.ndarray
    labels: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.labels)

    @staticmethod
    def empty(n_segments: int) -> HullSet:
        return HullSet(np.zeros((0, n_segments, 1, 3)), np.zeros((0, n_segments)), np.zeros(0, bool), ())

    def take(self, index: np.ndarray) -> HullSet:
        index = np.asarray(index, dtype=np.int64)
        return HullSet(
            self.points[index], self.radius[index], self.aabb[index], tuple(self.labels[i] for i in index)
        )

    def within(self, position: np.ndarray, reach: float) -> HullSet:
        """The sets whose grown hull comes within `reach` of `position` in some interval (cheap culling:
        a trajectory that stays within `reach` of `position` cannot touch the others)."""
        if self.size == 0:
            return self
        k, s, m, _ = self.points.shape
        flat = self.points.reshape(k * s, m, 3)
        x = np.broadcast_to(np.asarray(position, float), (k * s, 3))
        near = nearest_points(x, flat, np.repeat(self.aabb, s))
        dist = np.linalg.norm(near - x, axis=-1).reshape(k, s) - self.radius
        return self.take(np.flatnonzero((dist < reach).any(axis=1)))

    @staticmethod
    def concatenate(sets: list[HullSet]) -> HullSet:
        sets = [h for h in sets if h.size]
        if not sets:
            raise ValueError("concatenate needs at least one non-empty HullSet")
        m = max(h.points.shape[2] for h in sets)
        return HullSet(
            np.concatenate([_pad_points(h.points, m) for h in sets]),
            np.concatenate([h.radius for h in sets]),
            np.concatenate([h.aabb for h in sets]),
            tuple(label for h in sets for label in h.labels),
        )


def _pad_points(points: np.ndarray, m: int) -> np.ndarray:
    """Pad axis -2 to m by repeating the last point (repeats change neither hull nor min/max)."""
    extra = m - points.shape[-2]
    if extra <= 0:
        return points
    return np.concatenate([points, np.repeat(points[..., -1:, :], extra, axis=-2)], axis=-2)


def segment_times(t0: float, spline: BSpline) -> np.ndarray:
    """Absolute start and end times of the own trajectory's segments: (S + 1,)."""
    return t0 + np.linspace(0.0, spline.horizon, spline.n_segments + 1)


def obstacle_hulls(msg: dict, times: np.ndarray, margin: float, samples: int = 3) -> HullSet:
    """Grown hulls of every obstacle of an `obstacles` message over each interval [times[s],
    times[s+1]]: cores (sphere: centre; capped cylinder: its axis segment, a capsule containing it;
    box: its 8 corners), grown by the shape's radius plus `margin`. A moving obstacle's cores are
    taken at `samples` instants of the interval and the ball grows by speed * spacing / 2, which
    bounds where it can be between two instants (its speed never exceeds the speed column)."""
    shapes = np.asarray(msg["shapes"], dtype=np.int64)
    k = len(shapes)
    n_seg = len(times) - 1
    if k == 0:
        return HullSet.empty(n_seg)
    sizes = np.asarray(msg["sizes"], float)
    axes = np.asarray(msg["axes"], float)
    motion = np.asarray(msg["motion"], float)

    # Core points relative to the centre and the radius of the shape around them.
    grow = np.full(k, float(margin))
    cores: list[np.ndarray] = []
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    for j in range(k):
        if shapes[j] == int(ObstacleShape.SPHERE):
            grow[j] += sizes[j, 0]
            cores.append(np.zeros((1, 3)))
        elif shapes[j] == int(ObstacleShape.CYLINDER):
            grow[j] += sizes[j, 0]
            half = axes[j] / max(float(np.linalg.norm(axes[j])), _TINY) * sizes[j, 1]
            cores.append(np.stack([-half, half]))
        else:
            cores.append(signs * sizes[j])

    n = max(2, samples)
    u = np.linspace(0.0, 1.0, n)
    sample_t = times[:-1, None] + (times[1:] - times[:-1])[:, None] * u[None]  # (S, n)
    base = motion[:, [MotionColumn.BASE_X, MotionColumn.BASE_Y, MotionColumn.BASE_Z]]
    centres = np.broadcast_to(base[:, None, None, :], (k, n_seg, n, 3)).copy()
    moving = motion[:, MotionColumn.CODE] == int(MotionKind.TREFOIL)
    radius = np.repeat(grow[:, None], n_seg, axis=1)
    if moving.any():
        mv = motion[moving]
        width, speed, phase = (mv[:, c] for c in (MotionColumn.WIDTH, MotionColumn.SPEED, MotionColumn.PHASE))
        off = trefoil_offset(width[:, None, None], speed[:, None, None], phase[:, None, None], sample_t[None])
        centres[moving] += off
        spacing = (times[1:] - times[:-1]) / (n - 1)  # (S,)
        radius[moving] += 0.5 * speed[:, None] * spacing[None, :]
    # A static obstacle needs its core once; a moving one its core at every instant (in time order,
    # so a moving sphere's points are its path: the polyline the nearest-point proxy walks).
    per_obstacle = []
    for j in range(k):
        if moving[j]:
            pts = (centres[j][:, :, None, :] + cores[j][None, None]).reshape(n_seg, -1, 3)
        else:
            pts = np.broadcast_to(centres[j, :, :1] + cores[j][None], (n_seg, len(cores[j]), 3))
        per_obstacle.append(pts)
    m = max(p.shape[1] for p in per_obstacle)
    points = np.stack([_pad_points(p, m) for p in per_obstacle])
    is_box = shapes == int(ObstacleShape.BOX)
    labels = tuple(f"obstacle:{j}" for j in range(k))
    return HullSet(points, radius, is_box & ~moving, labels)


# ---------------------------------------------------------------------------------------------
# Trajectories' hulls over time intervals
# ---------------------------------------------------------------------------------------------


@functools.cache
def _interval_minvo_matrix() -> np.ndarray:
    """(4, 4) W with MINVO vertices = W @ (positions at 4 evenly spaced instants) of one cubic piece:
    samples -> power coefficients (inverse Vandermonde) -> MINVO vertices (A^-T, as trajectory.py)."""
    u = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    return np.linalg.inv(minvo_basis(3)).T @ np.linalg.inv(monomials(u, 3))


def trajectory_interval_vertices(
    spline: BSpline, cp: np.ndarray, t0: float, times: np.ndarray
) -> list[np.ndarray]:
    """For a trajectory (control points `cp` world frame, started at absolute `t0`, held at its end
    point afterwards), the points whose hull contains it over each interval [times[s], times[s+1]]:
    the MINVO vertices of each cubic piece flown in the interval (the interval is cut at the
    trajectory's knots), plus its end point if it ends within the interval. A list of (m_s, 3)."""
    w = _interval_minvo_matrix()
    duration = spline.horizon
    knots = np.linspace(0.0, duration, spline.n_segments + 1)
    pieces: list[tuple[int, float, float]] = []
    holds: list[bool] = []
    for s in range(len(times) - 1):
        a, b = float(times[s] - t0), float(times[s + 1] - t0)
        a = max(a, 0.0)
        holds.append(b > duration)
        hi = min(b, duration)
        if a >= hi:
            continue
        cuts = [a, *[kn for kn in knots if a < kn < hi], hi]
        pieces.extend((s, lo, up) for lo, up in zip(cuts[:-1], cuts[1:], strict=True) if up - lo > 1e-9)
    u = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    out: list[list[np.ndarray]] = [[] for _ in range(len(times) - 1)]
    if pieces:
        sample_t = np.concatenate([lo + (up - lo) * u for _, lo, up in pieces])
        # Samples on a knot are fine: positions are continuous, and 4 samples fix one cubic piece.
        pos = spline.evaluate(cp, sample_t).reshape(len(pieces), 4, 3)
        for (s, _, _), p in zip(pieces, pos, strict=True):
            out[s].append(w @ p)
    end = np.asarray(cp, float)[-1][None]
    return [
        np.concatenate([*groups, end] if hold or not groups else groups)
        for groups, hold in zip(out, holds, strict=True)
    ]


def agent_hulls(
    trajectories: dict[int, tuple[float, np.ndarray, float]], times: np.ndarray, radius: float
) -> HullSet:
    """Grown hulls of other drones' committed trajectories ({sender: (t0, cp world, duration)}) over
    the own segment intervals: the MINVO vertices of what they fly then, grown by `radius`."""
    n_seg = len(times) - 1
    if not trajectories:
        return HullSet.empty(n_seg)
    per_agent = []
    for _, (t0, cp, duration) in sorted(trajectories.items()):
        per_agent.append(trajectory_interval_vertices(BSpline(float(duration)), cp, float(t0), times))
    m = max(v.shape[0] for verts in per_agent for v in verts)
    points = np.stack([np.stack([_pad_points(v, m) for v in verts]) for verts in per_agent])
    labels = tuple(f"agent:{j}" for j in sorted(trajectories))
    return HullSet(points, np.full((len(labels), n_seg), float(radius)), np.zeros(len(labels), bool), labels)


# ---------------------------------------------------------------------------------------------
# Nearest points and separation
# ---------------------------------------------------------------------------------------------


def nearest_on_polyline(x: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Nearest point to x (B, 3) on the polyline through points (B, m, 3): (B, 3)."""
    if points.shape[1] == 1:
        return points[:, 0].copy()
    a, b = points[:, :-1], points[:, 1:]
    ab = b - a
    t = np.einsum("bsk,bsk->bs", x[:, None] - a, ab) / np.maximum(np.einsum("bsk,bsk->bs", ab, ab), _TINY)
    q = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    best = np.argmin(np.einsum("bsk,bsk->bs", q - x[:, None], q - x[:, None]), axis=1)
    return q[np.arange(len(x)), best]


def nearest_points(x: np.ndarray, points: np.ndarray, aabb: np.ndarray) -> np.ndarray:
    """Nearest point to x (B, 3) of each core (B, m, 3): a clamp into the box for `aabb` rows, the
    polyline through the points otherwise (a proxy for their hull: only used to pick directions)."""
    out = nearest_on_polyline(x, points)
    if aabb.any():
        lo, hi = points[aabb].min(axis=1), points[aabb].max(axis=1)
        out[aabb] = np.clip(x[aabb], lo, hi)
    return out


@dataclass(frozen=True)
class Planes:
    """Batch of planes n.x <= bound (n unit) for the own hull; `gap` = bound - max_i n.v_i: >= 0 when
    the own vertices satisfy the plane, i.e. the two sets are apart by at least the margin."""

    normal: np.ndarray  # (B, 3)
    bound: np.ndarray  # (B,)
    gap: np.ndarray  # (B,)


def axis_planes(own: np.ndarray, points: np.ndarray, radius: np.ndarray, aabb: np.ndarray) -> Planes:
    """Cheap separating planes, batched: own vertices (B, 4, 3) against cores (B, m, 3) grown by
    radius (B,). The direction joins approximate nearest points of the two (two rounds of
    alternating nearest points on polylines); the test along it is exact, so a non-negative gap
    proves separation, while a negative one may be a poor direction (the LP decides)."""
    centroid = own.mean(axis=1)
    p1 = nearest_points(centroid, points, aabb)
    x1 = nearest_on_polyline(p1, own)
    p2 = nearest_points(x1, points, aabb)
    d = p2 - x1
    norm = np.linalg.norm(d, axis=1)
    # Overlapping polylines give no direction: fall back to the centroids' difference.
    fallback = points.mean(axis=1) - centroid
    d = np.where(norm[:, None] > 1e-9, d, fallback)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), _TINY)
    bound = np.einsum("bmk,bk->bm", points, d).min(axis=1) - radius
    gap = bound - np.einsum("bvk,bk->bv", own, d).max(axis=1)
    return Planes(d, bound, gap)


@dataclass(frozen=True)
class SeparatingPlane:
    normal: np.ndarray  # (3,) unit, pointing from the own set to the other
    bound: float  # own side: normal . x <= bound (already moved by the margin)
    gap: float  # bound - max own projection (>= 0: separated with the margin)


@functools.cache
def _norm_directions() -> np.ndarray:
    """13 unit directions (axes, face and body diagonals): |d . n| <= 1 for all of them is a polytope
    between the unit ball and 1.2 times it, so the LP's widest slab is close to the Euclidean one."""
    dirs = [d for d in np.ndindex(3, 3, 3) if any(d)]
    dirs = np.array(dirs, dtype=float) - 1.0
    dirs = np.array([d for d in dirs if tuple(-d) > tuple(d)])  # one of each +-pair
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def separating_plane(
    own: np.ndarray, other: np.ndarray, margin: float = 0.0, eps: float = 1e-6
) -> SeparatingPlane | None:
    """The LP of MADER's separating planes: find n, c with n.v + c <= -t for the own vertices and
    n.w + c >= t for the other's, maximising t over n in a polytope close to the unit ball (the
    widest slab; HiGHS through scipy). None when t < eps: the hulls are not linearly separable.
    The returned plane is normalised and moved against the other set by `margin` (its grown ball);
    `gap` < 0 then means separable but closer than the margin."""
    own = np.atleast_2d(np.asarray(own, float))
    other = np.atleast_2d(np.asarray(other, float))
    # Shift to the own centroid: conditioning, and c stays small.
    origin = own.mean(axis=0)
    v, w = own - origin, other - origin
    dirs = _norm_directions()
    zeros = np.zeros((len(dirs), 2))
    a_ub = np.vstack(
        [
            np.hstack([v, np.ones((len(v), 1)), np.ones((len(v), 1))]),
            np.hstack([-w, -np.ones((len(w), 1)), np.ones((len(w), 1))]),
            np.hstack([dirs, zeros]),
            np.hstack([-dirs, zeros]),
        ]
    )
    b_ub = np.concatenate([np.zeros(len(v) + len(w)), np.ones(2 * len(dirs))])
    res = linprog(
        c=[0.0, 0.0, 0.0, 0.0, -1.0],
        A_ub=a_ub,
        b_ub=b_ub,
        bounds=[(None, None)] * 4 + [(None, 1e6)],
        method="highs",
    )
    if res.status != 0 or res.x[4] < eps:
        return None
    n = res.x[:3]
    n = n / max(float(np.linalg.norm(n)), _TINY)
    bound = float((w @ n).min()) - margin
    gap = bound - float((v @ n).max())
    return SeparatingPlane(n, bound + float(n @ origin), gap)


def segment_planes(
    own: np.ndarray, hulls: HullSet, use_lp: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Planes for one trajectory's segments against every hull: own vertices (S, 4, 3) world frame.
    Returns (normal (K, S, 3), bound (K, S), gap (K, S), lp_used (K, S) bool): the axis test first,
    then the LP for every pair it could not prove apart (when `use_lp`), keeping the wider gap."""
    k, s = hulls.radius.shape
    if k == 0:
        return np.zeros((0, s, 3)), np.zeros((0, s)), np.zeros((0, s)), np.zeros((0, s), bool)
    m = hulls.points.shape[2]
    own_b = np.broadcast_to(own[None], (k, s, 4, 3)).reshape(k * s, 4, 3)
    planes = axis_planes(
        own_b, hulls.points.reshape(k * s, m, 3), hulls.radius.reshape(-1), np.repeat(hulls.aabb, s)
    )
    normal = planes.normal.reshape(k, s, 3).copy()
    bound = planes.bound.reshape(k, s).copy()
    gap = planes.gap.reshape(k, s).copy()
    lp_used = np.zeros((k, s), bool)
    if use_lp:
        for kk, ss in zip(*np.nonzero(gap < 0.0), strict=True):
            plane = separating_plane(own[ss], hulls.points[kk, ss], float(hulls.radius[kk, ss]))
            lp_used[kk, ss] = True
            if plane is not None and plane.gap > gap[kk, ss]:
                normal[kk, ss], bound[kk, ss], gap[kk, ss] = plane.normal, plane.bound, plane.gap
    return normal, bound, gap, lp_used
