"""Physical contacts and safety-margin breaches, from analytic distances (no MuJoCo contacts).

With d the drone radius (the sphere containing its body, paper section II): two drones are in contact
when their centres are closer than 2d; a drone touches an obstacle when its centre is closer than d to
the obstacle's surface. A *margin breach* is a drone centre closer than 2d to an obstacle surface
(the paper's safety distance), counted apart from contacts. `world.sim` calls `check_contacts` at
every inner step with the obstacles' current poses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from comms.messages import ObstacleShape
from world.scenarios import Obstacle


@dataclass(frozen=True, eq=False)
class ObstacleGeometry:
    """Every obstacle's shape, grouped by kind so that distances are a few array operations."""

    n: int
    sphere_idx: np.ndarray
    sphere_radius: np.ndarray
    cylinder_idx: np.ndarray
    cylinder_axis: np.ndarray  # (m, 3) unit
    cylinder_radius: np.ndarray
    cylinder_half_length: np.ndarray
    box_idx: np.ndarray
    box_half_size: np.ndarray  # (m, 3)

    @classmethod
    def from_obstacles(cls, obstacles: Sequence[Obstacle]) -> ObstacleGeometry:
        def idx(shape: str) -> np.ndarray:
            return np.array([k for k, ob in enumerate(obstacles) if ob.shape == shape], dtype=np.int64)

        s, c, b = idx("sphere"), idx("cylinder"), idx("box")
        return cls(
            n=len(obstacles),
            sphere_idx=s,
            sphere_radius=np.array([obstacles[k].radius for k in s], dtype=float),
            cylinder_idx=c,
            cylinder_axis=np.array([obstacles[k].axis for k in c], dtype=float).reshape(-1, 3),
            cylinder_radius=np.array([obstacles[k].radius for k in c], dtype=float),
            cylinder_half_length=np.array([obstacles[k].half_length for k in c], dtype=float),
            box_idx=b,
            box_half_size=np.array([obstacles[k].half_size for k in b], dtype=float).reshape(-1, 3),
        )

    @classmethod
    def from_message(cls, shapes: np.ndarray, sizes: np.ndarray, axes: np.ndarray) -> ObstacleGeometry:
        """From an obstacles message's columns (comms/messages.py): ObstacleShape codes (K,), sizes
        (K, 3) as the message packs them (radius; radius and half length; half sizes) and axes (K, 3)."""
        shapes = np.asarray(shapes, dtype=np.int64).reshape(-1)
        sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
        axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)

        def idx(shape: ObstacleShape) -> np.ndarray:
            return np.flatnonzero(shapes == int(shape)).astype(np.int64)

        s, c, b = idx(ObstacleShape.SPHERE), idx(ObstacleShape.CYLINDER), idx(ObstacleShape.BOX)
        return cls(
            n=len(shapes),
            sphere_idx=s,
            sphere_radius=sizes[s, 0],
            cylinder_idx=c,
            cylinder_axis=axes[c],
            cylinder_radius=sizes[c, 0],
            cylinder_half_length=sizes[c, 1],
            box_idx=b,
            box_half_size=sizes[b],
        )

    def distances(self, points: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """Signed distance (m, negative inside) from each point (p, 3) to each obstacle surface, the
        obstacles centred at `centers` (n, 3): (p, n)."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.empty((len(points), self.n))
        if self.sphere_idx.size:
            rel = points[:, None, :] - centers[self.sphere_idx][None]
            out[:, self.sphere_idx] = np.linalg.norm(rel, axis=-1) - self.sphere_radius
        if self.cylinder_idx.size:
            rel = points[:, None, :] - centers[self.cylinder_idx][None]
            along = np.einsum("pmk,mk->pm", rel, self.cylinder_axis)
            radial = np.linalg.norm(rel - along[..., None] * self.cylinder_axis[None], axis=-1)
            dr = radial - self.cylinder_radius
            dz = np.abs(along) - self.cylinder_half_length
            outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
            out[:, self.cylinder_idx] = outside + np.minimum(np.maximum(dr, dz), 0.0)
        if self.box_idx.size:
            q = np.abs(points[:, None, :] - centers[self.box_idx][None]) - self.box_half_size[None]
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
            out[:, self.box_idx] = outside + np.minimum(q.max(axis=-1), 0.0)
        return out


@dataclass(frozen=True, eq=False)
class ContactReport:
    """One instant's contacts. Absent agents (not `present`) take part in nothing."""

    obstacle_distance: np.ndarray  # (n, k) centre to surface, signed
    agent_distance: np.ndarray  # (n, n) centre to centre, inf on the diagonal and for absent agents
    agent_contacts: list[tuple[int, int]]  # (i, j), i < j, centres closer than 2d
    obstacle_contacts: list[tuple[int, int]]  # (agent, obstacle), centre closer than d to the surface
    breaches: list[tuple[int, int]]  # (agent, obstacle), centre closer than 2d to the surface
    min_obstacle_distance: np.ndarray  # (n,), inf without obstacles
    min_agent_distance: np.ndarray  # (n,), inf without other present agents


def check_contacts(
    positions: np.ndarray,
    radius: float,
    geometry: ObstacleGeometry,
    obstacle_centers: np.ndarray,
    present: np.ndarray | None = None,
) -> ContactReport:
    """Contacts, breaches and minimum distances for drone centres `positions` (n, 3) of radius d."""
    positions = np.asarray(positions, dtype=float)
    n = len(positions)
    present = np.ones(n, dtype=bool) if present is None else np.asarray(present, dtype=bool)
    obs = geometry.distances(positions, np.asarray(obstacle_centers, dtype=float).reshape(-1, 3))
    obs[~present] = np.inf
    pair = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    absent = ~present
    pair[absent, :] = np.inf
    pair[:, absent] = np.inf
    np.fill_diagonal(pair, np.inf)
    ii, jj = np.nonzero(np.triu(pair < 2 * radius, k=1))
    ci, ck = np.nonzero(obs < radius)
    bi, bk = np.nonzero(obs < 2 * radius)
    return ContactReport(
        obstacle_distance=obs,
        agent_distance=pair,
        agent_contacts=list(zip(ii.tolist(), jj.tolist(), strict=True)),
        obstacle_contacts=list(zip(ci.tolist(), ck.tolist(), strict=True)),
        breaches=list(zip(bi.tolist(), bk.tolist(), strict=True)),
        min_obstacle_distance=obs.min(axis=1) if geometry.n else np.full(n, np.inf),
        min_agent_distance=pair.min(axis=1) if n > 1 else np.full(n, np.inf),
    )
