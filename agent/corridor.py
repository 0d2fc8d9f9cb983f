"""A convex free region around the drone, built from its own LiDAR scan: the safety corridor that
the planners' QP may keep every free control point inside.

Why: a clamped B-spline lies in the convex hull of its control points, so if every control point
is in a convex set that keeps a clearance c from every scanned point, so is the whole trajectory
(the pinned first three control points follow from the current state and are left alone; they
lie within v0*dt of the drone). No learned model is involved: this is the geometric safety layer
of docs/decisions.md, on top of the network's guess and the paper's learned row.

Construction (greedy separating planes, as in safe-flight-corridor planners seeded at one point):
take the scan's points nearest first; each point p not yet excluded adds the half-space
n . x <= n . p - c with n = p / |p| (the plane through p facing the drone, moved c towards it),
and every point with n . p' >= n . p is then excluded, since it lies at least c beyond that
half-space. When every point is excluded, each one is at least c from the intersection. The
planes of a trunk's front face exclude its flanks and the forest behind it, so a 10 % forest
needs about ten planes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CorridorConfig:
    """clearance_m: the distance every control point keeps from every scanned point (the drone's
    radius plus a margin for what moves between two scans); max_planes: a cap on the planes (the
    nearest first), beyond which the farthest points are not excluded (`Corridor.complete`);
    share: the fraction of each return's distance the drone may claim. 1 claims everything up to
    the clearance; 0.5 claims half (a buffered Voronoi cell): two drones that both fly inside such
    corridors claim disjoint space even when they fly at each other, which 1 does not guarantee
    (every return is taken as static), at the price of half the room near static obstacles."""

    clearance_m: float = 0.3
    max_planes: int = 24
    share: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.clearance_m) and self.clearance_m > 0):
            raise ValueError(f"CorridorConfig.clearance_m must be positive metres, got {self.clearance_m}")
        if not 0 < self.share <= 1:
            raise ValueError(f"CorridorConfig.share must be in (0, 1], got {self.share}")
        if self.max_planes < 1:
            raise ValueError(f"CorridorConfig.max_planes must be at least 1, got {self.max_planes}")


@dataclass(frozen=True)
class Corridor:
    """The half-spaces normals @ x <= share * reach - clearance_m (ego frame): each plane's point is
    at distance `reach` along its normal. Which points a plane excludes does not depend on the
    clearance or the share, so the same planes with a smaller clearance (`relaxed`) are still a
    valid corridor."""

    normals: np.ndarray  # (P, 3) unit
    reach: np.ndarray  # (P,) n . p of each plane's point
    clearance_m: float
    complete: bool  # every scanned point excluded (False when max_planes cut it short)
    share: float | np.ndarray = 1.0  # one for all planes, or one per plane (with_shares)
    plane_points: np.ndarray | None = None  # (P,) each plane's index among the scan's points

    @property
    def n_planes(self) -> int:
        return int(self.reach.shape[0])

    @property
    def offsets(self) -> np.ndarray:
        return self.share * self.reach - self.clearance_m

    def with_shares(self, shares: np.ndarray) -> Corridor:
        """The same planes, each with its own share (P,): a steady surface's plane may claim more
        than one that may belong to a drone flying at this one (steady_shares)."""
        shares = np.asarray(shares, float)
        return Corridor(self.normals, self.reach, self.clearance_m, self.complete, shares, self.plane_points)

    def relaxed(self, clearance_m: float) -> Corridor:
        """The same planes, keeping a smaller clearance (the projection's fallback when the full one
        cannot hold with the limits: a drone that an obstacle came too close to backs off less)."""
        return Corridor(self.normals, self.reach, clearance_m, self.complete, self.share, self.plane_points)

    def violation(self, points: np.ndarray) -> np.ndarray:
        """How far each point (K, 3) lies outside the corridor (0 inside), metres."""
        if self.n_planes == 0:
            return np.zeros(len(points))
        return np.maximum((np.asarray(points) @ self.normals.T - self.offsets).max(axis=1), 0.0)


def standoff(config: CorridorConfig) -> float:
    """How far from a static return the corridor keeps the drone itself: clearance / share."""
    return config.clearance_m / config.share


def for_route(config: CorridorConfig, route_clearance_m: float) -> CorridorConfig:
    """The corridor for a guide route that keeps only `route_clearance_m` from the returns (a narrow
    passage, ScanGuideConfig.narrow_clearances_m): the share raised so that the standoff is the
    route's, never below the configured share nor above 1. A route as wide as the standoff, or
    wider, gets `config` itself."""
    if route_clearance_m >= standoff(config):
        return config
    share = min(1.0, max(config.share, config.clearance_m / route_clearance_m))
    return dataclasses.replace(config, share=share)


# A return counts as steady when its guide-memory voxel was hit on each of this many ticks (0.53 s at
# 15 Hz): a pillar's are, a drone or an obstacle flying past is not (it leaves a 0.2 m voxel in a few).
STEADY_TICKS = 8


def route_corridor(points: np.ndarray, config: CorridorConfig, guide: Any, goal_rel: np.ndarray) -> Corridor:
    """The scan corridor of this tick for a planner aimed along `guide` (a ScanGuide, or None). Where
    the guide's route is a narrow one (ScanGuideConfig.narrow_clearances_m), the planes of steady
    returns (ScanGuide.steady) claim what the route needs (for_route); the others keep the configured
    share, so that two drones meeting in the passage still claim disjoint space."""
    corridor = scan_corridor(points, config)
    if guide is None or not guide.config.narrow_clearances_m:
        return corridor
    raised = for_route(config, guide.route_clearance_m).share
    if raised == config.share or corridor.n_planes == 0:
        return corridor
    steady = guide.steady(points, goal_rel, STEADY_TICKS)
    return corridor.with_shares(np.where(steady[corridor.plane_points], raised, config.share))


def narrow_ladder(config: CorridorConfig | None) -> tuple[float, ...]:
    """The narrower standoffs a guide may fall back on inside this corridor: its bare clearance (share
    1), when that is below the standoff; none without a corridor."""
    if config is None or config.clearance_m >= standoff(config):
        return ()
    return (config.clearance_m,)


def scan_corridor(points: np.ndarray, config: CorridorConfig) -> Corridor:
    """The corridor of one scan: points (m, 3), offsets from the drone (world axes). Points at the
    drone's own centre (closer than 1 mm) carry no direction and are skipped."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if not np.isfinite(pts.sum()):
        raise ValueError("scan points contain NaN or inf; the corridor needs finite points")
    dist = np.linalg.norm(pts, axis=1)
    keep = dist > 1e-3
    order = np.argsort(dist[keep], kind="stable")
    pts, dist = pts[keep][order], dist[keep][order]
    alive = np.ones(len(pts), dtype=bool)
    planes: list[int] = []
    complete = True
    for i in range(len(pts)):
        if not alive[i]:
            continue
        if len(planes) == config.max_planes:
            complete = False
            break
        planes.append(i)
        # Exclude every later point beyond this plane (n . p' >= n . p = |p|; 1e-9: p itself).
        later = slice(i, None)
        alive[later] &= pts[later] @ (pts[i] / dist[i]) < dist[i] - 1e-9
    normals = pts[planes] / dist[planes, None] if planes else np.zeros((0, 3))
    index = np.flatnonzero(keep)[order][planes] if planes else np.zeros(0, np.int64)
    return Corridor(normals, dist[planes], config.clearance_m, complete, config.share, index)
