"""Global guidance of the expert: a cost-to-go field to the drone's goal over a grid of the static
obstacles (Dijkstra, scipy's csgraph), whose path gives the local goal R metres ahead. A straight-line
local goal leaves drones parked in pockets of trunks (a local minimum of the 1 s horizon); MADER
takes its guide from a global planner for the same reason. Guidance only: safety is the planes' job.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from agent.scan_guide import path_prefix
from comms.messages import MotionColumn, MotionKind, ObstacleShape
from comms.obstacle_geometry import box_sdf, cylinder_sdf, sphere_sdf


def _blocked(lo: np.ndarray, res: float, shape: tuple[int, ...], msg: dict, clearance: float) -> np.ndarray:
    """(prod(shape),) True for grid cells whose centre is within `clearance` of a static obstacle. Each
    obstacle is tested only on the block of cells inside its bounding box (trunks are long and thin)."""
    blocked = np.zeros(shape, bool)
    shapes = np.asarray(msg["shapes"], dtype=np.int64)
    centers, sizes, axes = (np.asarray(msg[k], float) for k in ("centers", "sizes", "axes"))
    static = np.asarray(msg["motion"], float)[:, MotionColumn.CODE] == int(MotionKind.STATIC)
    dims = np.array(shape)
    for j in np.flatnonzero(static):
        if shapes[j] == int(ObstacleShape.SPHERE):
            half = np.full(3, sizes[j, 0])
        elif shapes[j] == int(ObstacleShape.CYLINDER):
            axis = axes[j] / max(float(np.linalg.norm(axes[j])), 1e-12)
            # The box around a cylinder: the axis' extent plus the radius across it.
            half = np.abs(axis) * sizes[j, 1] + sizes[j, 0] * np.sqrt(np.maximum(0.0, 1.0 - axis**2))
        else:
            half = sizes[j]
        first = np.clip(np.floor((centers[j] - half - clearance - lo) / res).astype(int), 0, dims)
        last = np.clip(np.ceil((centers[j] + half + clearance - lo) / res).astype(int) + 1, 0, dims)
        if np.any(last <= first):
            continue
        axes_idx = [np.arange(a, b) for a, b in zip(first, last, strict=True)]
        block = np.stack(np.meshgrid(*axes_idx, indexing="ij"), axis=-1)
        pts = lo + block.reshape(-1, 3) * res
        if shapes[j] == int(ObstacleShape.SPHERE):
            d = sphere_sdf(pts, centers[j], sizes[j, 0])
        elif shapes[j] == int(ObstacleShape.CYLINDER):
            d = cylinder_sdf(pts, centers[j], axis, sizes[j, 0], sizes[j, 1])
        else:
            d = box_sdf(pts, centers[j], sizes[j])
        sub = tuple(slice(a, b) for a, b in zip(first, last, strict=True))
        blocked[sub] |= (d < clearance).reshape(block.shape[:3])
    return blocked.reshape(-1)


class _StaticObstacles:
    """The static obstacles of a message, for exact distances to many points at once."""

    def __init__(self, msg: dict) -> None:
        shapes = np.asarray(msg["shapes"], dtype=np.int64)
        static = np.asarray(msg["motion"], float)[:, MotionColumn.CODE] == int(MotionKind.STATIC)
        centers, sizes, axes = (np.asarray(msg[k], float) for k in ("centers", "sizes", "axes"))
        sph = [j for j in np.flatnonzero(static) if shapes[j] == int(ObstacleShape.SPHERE)]
        cyl = [j for j in np.flatnonzero(static) if shapes[j] == int(ObstacleShape.CYLINDER)]
        self.boxes = [
            (centers[j], sizes[j]) for j in np.flatnonzero(static) if shapes[j] == int(ObstacleShape.BOX)
        ]
        self.sph_c, self.sph_r = centers[sph], sizes[sph, 0]
        self.cyl_c, self.cyl_r, self.cyl_h = centers[cyl], sizes[cyl, 0], sizes[cyl, 1]
        ax = axes[cyl]
        self.cyl_a = ax / np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-12)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) distance from each point to the nearest static obstacle's surface (inf if none)."""
        out = np.full(len(points), np.inf)
        if len(self.sph_c):
            d = np.linalg.norm(points[:, None] - self.sph_c[None], axis=-1) - self.sph_r[None]
            out = np.minimum(out, d.min(axis=1))
        if len(self.cyl_c):
            rel = points[:, None] - self.cyl_c[None]  # (n, C, 3)
            along = np.einsum("nca,ca->nc", rel, self.cyl_a)
            radial = np.linalg.norm(rel - along[..., None] * self.cyl_a[None], axis=-1)
            dr, dz = radial - self.cyl_r[None], np.abs(along) - self.cyl_h[None]
            d = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0)) + np.minimum(np.maximum(dr, dz), 0.0)
            out = np.minimum(out, d.min(axis=1))
        for centre, half in self.boxes:
            out = np.minimum(out, box_sdf(points, centre, half))
        return out


def static_within(msg: dict, position: np.ndarray, distance: float) -> np.ndarray:
    """Indices of the static obstacles whose surface is within `distance` m of `position` (sorted)."""
    shapes = np.asarray(msg["shapes"], dtype=np.int64)
    centers, sizes, axes = (np.asarray(msg[k], float) for k in ("centers", "sizes", "axes"))
    static = np.asarray(msg["motion"], float)[:, MotionColumn.CODE] == int(MotionKind.STATIC)
    point = np.asarray(position, float)[None]
    near = []
    for j in np.flatnonzero(static):
        if shapes[j] == int(ObstacleShape.SPHERE):
            d = sphere_sdf(point, centers[j], sizes[j, 0])
        elif shapes[j] == int(ObstacleShape.CYLINDER):
            axis = axes[j] / max(float(np.linalg.norm(axes[j])), 1e-12)
            d = cylinder_sdf(point, centers[j], axis, sizes[j, 0], sizes[j, 1])
        else:
            d = box_sdf(point, centers[j], sizes[j])
        if d[0] <= distance:
            near.append(j)
    return np.asarray(near, dtype=np.int64)


def select_obstacles(msg: dict, index: np.ndarray) -> dict:
    """The obstacles message restricted to the rows `index` (other fields unchanged)."""
    rows = ("shapes", "centers", "sizes", "axes", "motion")
    return {k: (np.asarray(v)[index] if k in rows else v) for k, v in msg.items()}


_NEIGHBOURHOODS = [np.array(list(itertools.product(range(-r, r + 1), repeat=3))) for r in (2, 4)]


class Guidance:
    """Cost-to-go to `goal` on a grid (cell `resolution` m) over the box spanned by `start` and `goal`
    grown by `padding` m; cells whose centre is closer than `clearance` + half a cell to a static obstacle are
    blocked. `local_goal(position, distance)` walks the shortest path from the drone's cell."""

    def __init__(
        self,
        obstacles: dict,
        start: np.ndarray,
        goal: np.ndarray,
        clearance: float,
        resolution: float = 0.5,
        padding: float = 6.0,
    ) -> None:
        self.goal = np.asarray(goal, float)
        start = np.asarray(start, float)
        self.lo = np.minimum(start, self.goal) - padding
        self.res = float(resolution)
        self.shape = tuple(
            int(n) for n in np.ceil((np.maximum(start, self.goal) + padding - self.lo) / self.res) + 1
        )
        grid = np.stack(np.meshgrid(*[np.arange(n) for n in self.shape], indexing="ij"), axis=-1).reshape(
            -1, 3
        )
        self.centres = self.lo + grid * self.res
        # Cells get half a cell more: a straight move between two free cells then keeps about the
        # clearance too (cell centres alone would let the path graze trunks between them).
        free = ~_blocked(self.lo, self.res, self.shape, obstacles, clearance + 0.5 * self.res)
        self._static = _StaticObstacles(obstacles)
        self.clearance = float(clearance)
        self.free = free
        self._solve()

    def _solve(self) -> None:
        """Dijkstra from the goal over the 26-connected graph of the free cells."""
        free = self.free
        goal_cell = self._cell(self.goal)
        free[goal_cell] = True
        idx = np.arange(len(free)).reshape(self.shape)
        rows, cols, weights = [], [], []
        for off in itertools.product((-1, 0, 1), repeat=3):
            if off <= (0, 0, 0):
                continue  # one direction of each neighbour pair
            src = idx[tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, self.shape, strict=True))]
            dst = idx[tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, self.shape, strict=True))]
            src, dst = src.reshape(-1), dst.reshape(-1)
            keep = free[src] & free[dst]
            rows.append(src[keep])
            cols.append(dst[keep])
            weights.append(np.full(int(keep.sum()), self.res * float(np.linalg.norm(off))))
        n = len(free)
        graph = coo_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        )
        self.cost, self.pred = dijkstra(
            graph.tocsr(), directed=False, indices=goal_cell, return_predecessors=True
        )

    def block_route(
        self, position: np.ndarray, ahead_m: tuple[float, float] = (0.5, 2.5), radius_m: float = 0.75
    ) -> int:
        """Block the route the drone is stuck on: the cells within `radius_m` of the path between
        `ahead_m` metres ahead (never the drone's own surroundings nor the goal's), then solve again.
        Returns how many cells were blocked."""
        position = np.asarray(position, float)
        cell = self._start_cell(position)
        if cell is None:
            return 0
        points, walked, prev = [], 0.0, position
        while cell >= 0 and walked <= ahead_m[1]:
            point = self.centres[cell]
            walked += float(np.linalg.norm(point - prev))
            if walked >= ahead_m[0]:
                points.append(point)
            prev, cell = point, int(self.pred[cell])
        if not points:
            return 0
        near = np.zeros(len(self.free), bool)
        for p in points:
            near |= np.linalg.norm(self.centres - p, axis=1) <= radius_m
        near &= np.linalg.norm(self.centres - position, axis=1) > ahead_m[0]
        near &= np.linalg.norm(self.centres - self.goal, axis=1) > 1.0
        near &= self.free
        count = int(near.sum())
        if not count:
            return 0
        self.free[near] = False
        self._solve()
        if not self.reaches_goal(position):
            # The stuck route was the only one (a closed corridor's one passage): blocking it would
            # leave the drone with no route at all, so keep it and let the planner wait it out.
            self.free[near] = True
            self._solve()
            return 0
        return count

    def reaches_goal(self, position: np.ndarray) -> bool:
        """Does the drone at `position` join a grid route to the goal?"""
        cell = self._start_cell(position)
        return cell is not None and bool(np.isfinite(self.cost[cell]))

    def _cell(self, x: np.ndarray) -> int:
        ijk = np.clip(
            np.round((np.asarray(x, float) - self.lo) / self.res).astype(int), 0, np.array(self.shape) - 1
        )
        return int(np.ravel_multi_index(tuple(ijk), self.shape))

    def _start_cell(self, position: np.ndarray) -> int | None:
        """Where the drone joins the grid path: among the reachable cells within two cells (then four),
        the one of least distance + cost-to-go that the drone sees in a straight line (a drone near
        obstacles sits in a cell the grid calls blocked, and the nearest reachable cell may lie across
        a gap too narrow to fly); the nearest reachable one if none is visible."""
        position = np.asarray(position, float)
        ijk = np.round((position - self.lo) / self.res).astype(int)
        if np.any(ijk < 0) or np.any(ijk >= np.array(self.shape)):
            return None
        fallback = None
        for hood in _NEIGHBOURHOODS:
            cells = ijk + hood
            inside = np.all((cells >= 0) & (cells < np.array(self.shape)), axis=1)
            flat = np.ravel_multi_index(tuple(cells[inside].T), self.shape)
            flat = flat[np.isfinite(self.cost[flat])]
            if not flat.size:
                continue
            dist = np.linalg.norm(self.centres[flat] - position, axis=1)
            if fallback is None:
                fallback = int(flat[np.argmin(dist)])
            order = np.argsort(dist + self.cost[flat])
            seen = self.visible_many(position, self.centres[flat[order]])
            if seen.any():
                return int(flat[order[np.argmax(seen)]])
        return fallback

    def visible(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Does the segment a-b keep the clearance from every static obstacle (exact distances, sampled
        every 10 cm)? A drone already closer than the clearance (it may be, by up to the planner's
        reliefs) only needs the segment not to get closer than it is."""
        return bool(self.visible_many(a, np.asarray(b, float)[None])[0])

    def visible_many(self, a: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """`visible` from a to each of targets (C, 3): (C,) bool, in one batch."""
        a = np.asarray(a, float)
        length = float(np.linalg.norm(targets - a, axis=1).max()) if len(targets) else 0.0
        n = max(2, int(np.ceil(length / 0.1)) + 1)
        u = np.linspace(0.0, 1.0, n)[1:]
        pts = a + u[None, :, None] * (targets - a)[:, None, :]  # (C, n-1, 3)
        d = self._static.distance(pts.reshape(-1, 3)).reshape(len(targets), -1)
        d0 = float(self._static.distance(a[None])[0])
        return d.min(axis=1) >= min(self.clearance, d0) - 1e-3

    def local_goal(self, position: np.ndarray, distance: float) -> np.ndarray:
        """The farthest point within `distance` m of path along the shortest grid path to the goal that
        the drone sees in a straight line (with the clearance): pure pursuit that does not aim through
        the trunk the path bends around. The goal itself when nearer than `distance` and in sight; the
        straight-line point when the drone is off the grid or cut off from the goal."""
        position = np.asarray(position, float)
        straight = self.goal - position
        dist_goal = float(np.linalg.norm(straight))
        if dist_goal <= distance and self.visible(position, self.goal):
            return self.goal.copy()
        fallback = position + straight * min(1.0, distance / max(dist_goal, 1e-12))
        cell = self._start_cell(position)
        if cell is None:
            return fallback
        # The path's points up to `distance` of arc (the last one interpolated at exactly that).
        path = []
        while cell >= 0:
            path.append(self.centres[cell] if self.pred[cell] >= 0 else self.goal)
            cell = int(self.pred[cell])
        points = path_prefix(position, path, distance)
        seen = self.visible_many(position, points)
        return points[int(np.flatnonzero(seen)[-1])] if seen.any() else points[0]
