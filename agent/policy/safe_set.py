"""Definition 1 of the paper: is a trajectory in the safe set of a point cloud? The labels of the
collision branch's training (eq. 7) come from here, and so do the random trajectories they label
(Algorithm 2: "generate random trajectories, solve the QP with the initial conditions and physical
limitations, add them to S_i according to Definition 1").

A trajectory q (10 control points per axis) is safe when every point of each segment's MINVO
position hull ("outer simplex", a tetrahedron: `BSpline.minvo_position_map`) stays farther than a
margin from every point of the joint point cloud: all drones' scans at that tick, in world frame,
which include the other drones' hulls. The paper's margin is 2d; its training labels shrink "the
safety distance from the drone's size at the trajectory's initiation to 0 at its termination".
Reading: the margin falls linearly from `margin_start` (2d) at t0 to
`margin_end` (0) at t_f, and a segment is held to the margin at its start time, the largest over it.

The drone's own hull is in its neighbours' scans, so points within `radius` (+ 1 mm) of its own
centre are not obstacles to it (`cloud_without_self`); without that every trajectory would be unsafe.

Distances are exact (closest point on each face of a tetrahedron, 0 inside, degenerate hulls of a
hovering drone included); a KD-tree of the cloud (scipy) keeps the work to the points near a hull.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from agent.projection import Projector
from comms.trajectory import BSpline, control_points_from_q, q_from_control_points

_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  # face k leaves out vertex k
_SELF_SLACK_M = 1e-3


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (P, 3) to each triangle (T, 3, 3): (P, T). Degenerate
    triangles (an edge, a point) are handled. Closest-point regions as in Ericson, "Real-Time
    Collision Detection", 5.1.5."""
    p = np.asarray(points, dtype=float)[:, None, :]  # (P, 1, 3)
    tri = np.asarray(triangles, dtype=float)
    a, b, c = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]  # (1, T, 3)
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c

    def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("...k,...k->...", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    tiny = 1e-300

    # Start from the face interior, then let each Voronoi region of a vertex or edge override it.
    denom = va + vb + vc
    safe = np.where(np.abs(denom) > tiny, denom, 1.0)
    v, w = vb / safe, vc / safe
    closest = a + ab * v[..., None] + ac * w[..., None]

    def override(mask: np.ndarray, value: np.ndarray) -> None:
        nonlocal closest
        closest = np.where(mask[..., None], value, closest)

    # Ericson tests the regions in the order A, B, AB, C, AC, BC, face and stops at the first that
    # holds; overriding in the reverse order gives the same answer where tests overlap (degenerate).
    bc_den = (d4 - d3) + (d5 - d6)
    # An edge region needs a genuine edge: Ericson's tests assume a non-degenerate triangle, and with
    # a == b every point would fall in "edge AB".
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0) & (bc_den > tiny)
    override(on_bc, b + (c - b) * ((d4 - d3) / np.where(bc_den > tiny, bc_den, 1.0))[..., None])
    ac_den = d2 - d6
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0) & (ac_den > tiny)
    override(on_ac, a + ac * (d2 / np.where(ac_den > tiny, ac_den, 1.0))[..., None])
    override((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, closest.shape))
    ab_den = d1 - d3
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0) & (ab_den > tiny)
    override(on_ab, a + ab * (d1 / np.where(ab_den > tiny, ab_den, 1.0))[..., None])
    override((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, closest.shape))
    override((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, closest.shape))
    return np.linalg.norm(p - closest, axis=-1)


def point_tetrahedron_distance(points: np.ndarray, tetrahedra: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point (P, 3) to each solid tetrahedron (T, 4, 3): (P, T), 0
    inside. Flat tetrahedra (a hull that lost a dimension) are distances to their faces."""
    tets = np.asarray(tetrahedra, dtype=float)
    points = np.asarray(points, dtype=float)
    faces = tets[:, _FACES]  # (T, 4, 3, 3)
    dist = point_triangle_distance(points, faces.reshape(-1, 3, 3)).reshape(len(points), len(tets), 4)
    dist = dist.min(axis=-1)
    # Inside: on the same side of every face as the vertex that face leaves out.
    normals = np.cross(faces[:, :, 1] - faces[:, :, 0], faces[:, :, 2] - faces[:, :, 0])  # (T, 4, 3)
    opposite = np.einsum("tfk,tfk->tf", normals, tets - faces[:, :, 0])  # (T, 4)
    side = np.einsum("tfk,ptfk->ptf", normals, points[:, None, None, :] - faces[None, :, :, 0])
    solid = (np.abs(opposite) > 1e-12).all(axis=-1)  # (T,)
    inside = solid[None] & (side * opposite[None] >= 0).all(axis=-1)
    return np.where(inside, 0.0, dist)


def joint_cloud(positions: np.ndarray, scans: Sequence[np.ndarray]) -> np.ndarray:
    """All drones' scans (world-frame offsets from each drone's centre) as one world-frame cloud."""
    parts = [
        np.asarray(p, dtype=float) + np.asarray(s, dtype=float).reshape(-1, 3)
        for p, s in zip(positions, scans, strict=True)
    ]
    return np.concatenate(parts + [np.zeros((0, 3))])


def cloud_without_self(cloud: np.ndarray, position: np.ndarray, radius: float) -> np.ndarray:
    """The cloud less the points on this drone's own hull (its neighbours see it)."""
    cloud = np.asarray(cloud, dtype=float).reshape(-1, 3)
    keep = np.linalg.norm(cloud - np.asarray(position, dtype=float), axis=1) > radius + _SELF_SLACK_M
    return cloud[keep]


@dataclass(frozen=True)
class SafeSetLabeller:
    """Labels trajectories (world-frame control points) as in or out of Definition 1's safe set."""

    spline: BSpline
    margin_start: float  # m, at t0: the paper's 2d
    margin_end: float = 0.0  # m, at t_f

    def __post_init__(self) -> None:
        if not (self.margin_start >= 0 and self.margin_end >= 0):
            raise ValueError(f"margins must be >= 0 m, got {self.margin_start} and {self.margin_end}")

    def segment_margins(self) -> np.ndarray:
        """(n_seg,) the margin each segment is held to: the value at its start time."""
        starts = np.arange(self.spline.n_segments) / self.spline.n_segments
        return self.margin_start + (self.margin_end - self.margin_start) * starts

    def hulls(self, control_points: np.ndarray) -> np.ndarray:
        """(B, n_seg, 4, 3) MINVO position hulls of control points (B, 10, 3)."""
        return np.einsum("svc,bck->bsvk", self.spline.minvo_position_map(), np.asarray(control_points, float))

    def violations(self, control_points: np.ndarray, cloud: np.ndarray) -> np.ndarray:
        """(B, n_seg) distance from each segment's hull to the nearest cloud point where that is
        within the segment's margin (a violation), inf where it is not. Only the cloud points near a
        hull (KD-tree ball of its reach plus its margin) are measured."""
        cps = np.asarray(control_points, dtype=float).reshape(-1, self.spline.n_control, 3)
        hulls = self.hulls(cps)
        out = np.full(hulls.shape[:2], np.inf)
        cloud = np.asarray(cloud, dtype=float).reshape(-1, 3)
        if not len(cloud):
            return out
        tree = cKDTree(cloud)
        centres = hulls.mean(axis=2)  # (B, S, 3)
        reach = np.linalg.norm(hulls - centres[:, :, None], axis=-1).max(axis=-1)  # (B, S)
        margins = self.segment_margins()
        for b, s in np.ndindex(*hulls.shape[:2]):
            near = tree.query_ball_point(centres[b, s], reach[b, s] + margins[s])
            if near:
                out[b, s] = point_tetrahedron_distance(cloud[near], hulls[b, s][None])[:, 0].min()
        return np.where(out <= margins, out, np.inf)

    def is_safe(self, control_points: np.ndarray, cloud: np.ndarray) -> np.ndarray:
        """(B,) True where every segment keeps more than its margin from every cloud point."""
        return np.isinf(self.violations(control_points, cloud)).all(axis=-1)


def sample_trajectories(
    projector: Projector,
    v0: np.ndarray,
    a0: np.ndarray,
    count: int,
    rng: np.random.Generator,
    bend: float = 0.25,
) -> np.ndarray:
    """`count` random feasible trajectories from the drone's state, as ego-frame control points
    (count, 10, 3) starting at the origin. Each guess is a straight line to an end drawn uniformly
    in the ball the velocity limit can reach over the horizon, its control points jittered by
    `bend` x that reach (Gaussian), then projected by the QP onto the initial conditions (0, v0,
    a0) and the limits. The paper does not say how its 560k were drawn; this spreads them over
    every direction and length the drone can fly, curved ones included."""
    spline = projector.spline
    reach = float(np.min(projector.limits.v_max)) * spline.horizon
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    ends = direction * reach * rng.uniform(0.0, 1.0, size=(count, 1)) ** (1 / 3)
    fraction = np.linspace(0.0, 1.0, spline.n_control)
    guesses = fraction[None, :, None] * ends[:, None, :]
    guesses += rng.normal(scale=bend * reach, size=guesses.shape)
    out = np.empty_like(guesses)
    for k, guess in enumerate(guesses):
        q = projector.project(q_from_control_points(guess), v0, a0).q
        out[k] = control_points_from_q(q)
    return out
