"""360-degree LiDAR by ray casting: one `mujoco.mj_multiRay` call per drone per scan, the drone's own
body excluded, range R, at most `max_points` hits returned as float32 world-frame offsets from the
drone. `scan_python_loop` (one `mj_ray` per ray) is the reference the fast path is tested against.

Pattern: a Fibonacci sphere of `n_rays` directions (default 1504), fixed in the drone's body frame and
rotated by its attitude: near-uniform over the full sphere (about 0.09 rad between neighbouring rays,
so 0.37 m apart at 4 m), with no pole clustering as in elevation x azimuth rings. When more rays hit
than `max_points`, the nearest hits are kept (they matter most for safety), ties by ray order.
Visible: obstacles (group 0) and other drones' hulls (group 1, their bounding spheres of radius d);
visual geoms (group 2) are not.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from world.model import GROUP_HULL, GROUP_OBSTACLE

DEFAULT_RAYS = 1504
LIDAR_GEOMGROUP = np.zeros(6, dtype=np.uint8)
LIDAR_GEOMGROUP[[GROUP_OBSTACLE, GROUP_HULL]] = 1


def fibonacci_directions(n: int = DEFAULT_RAYS) -> np.ndarray:
    """n unit vectors on the Fibonacci (golden-angle) spiral, z from +1 to -1: (n, 3) float64."""
    k = np.arange(n, dtype=float)
    z = 1.0 - (2.0 * k + 1.0) / n
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _select(directions: np.ndarray, dist: np.ndarray, max_range: float, max_points: int) -> np.ndarray:
    # mj_multiRay's cutoff only culls whole geoms; a geom straddling the range can report a longer hit.
    hit = np.flatnonzero((dist >= 0.0) & (dist <= max_range))
    if hit.size > max_points:
        hit = hit[np.argsort(dist[hit], kind="stable")[:max_points]]
    return (directions[hit] * dist[hit, None]).astype(np.float32)


def scan_multiray(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    origin: np.ndarray,
    directions: np.ndarray,
    body_exclude: int,
    max_range: float,
    max_points: int,
    geomgroup: np.ndarray = LIDAR_GEOMGROUP,
) -> np.ndarray:
    """Hits of world-frame unit `directions` (n, 3) from `origin`, excluding body `body_exclude`: one
    mj_multiRay call. Needs mj_kinematics to have run on `data`. Returns (m, 3) float32 offsets."""
    n = len(directions)
    vec = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1)
    geomid = np.empty(n, dtype=np.int32)
    dist = np.empty(n, dtype=np.float64)
    mujoco.mj_multiRay(
        model,
        data,
        np.asarray(origin, dtype=np.float64),
        vec,
        geomgroup,
        1,
        int(body_exclude),
        geomid,
        dist,
        None,
        n,
        float(max_range),
    )  # normal=None must be passed explicitly in MuJoCo 4.0
    return _select(directions, dist, max_range, max_points)


def scan_python_loop(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    origin: np.ndarray,
    directions: np.ndarray,
    body_exclude: int,
    max_range: float,
    max_points: int,
    geomgroup: np.ndarray = LIDAR_GEOMGROUP,
) -> np.ndarray:
    """The same scan with one mj_ray call per ray (the slow baseline for tests and benchmarks)."""
    origin = np.asarray(origin, dtype=np.float64)
    directions = np.ascontiguousarray(directions, dtype=np.float64)
    geomid = np.empty(1, dtype=np.int32)
    dist = np.empty(len(directions), dtype=np.float64)
    for k, v in enumerate(directions):
        dist[k] = mujoco.mj_ray(model, data, origin, v, geomgroup, 1, int(body_exclude), geomid)
    return _select(directions, dist, max_range, max_points)


class Lidar:
    """A body-mounted LiDAR shared by all drones of one model (same pattern, range and cap)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        n_rays: int = DEFAULT_RAYS,
        max_range: float = 4.0,
        max_points: int = 1500,
    ) -> None:
        self.model = model
        self.body_directions = fibonacci_directions(n_rays)
        self.max_range = float(max_range)
        self.max_points = int(max_points)
        self._pool: ThreadPoolExecutor | None = None
        self._pool_threads = 0

    def world_directions(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """The pattern rotated by the body's attitude: (n, 3)."""
        rot = data.xmat[body_id].reshape(3, 3)
        return self.body_directions @ rot.T

    def _cast(self, caster, data: mujoco.MjData, body_id: int) -> np.ndarray:
        return caster(
            self.model,
            data,
            data.xpos[body_id],
            self.world_directions(data, body_id),
            body_id,
            self.max_range,
            self.max_points,
        )

    def scan(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """One drone's scan: (m, 3) float32 world-frame offsets from its centre, m <= max_points."""
        return self._cast(scan_multiray, data, body_id)

    def scan_many(self, data: mujoco.MjData, body_ids: list[int], threads: int = 2) -> list[np.ndarray]:
        """`scan` for several drones, on `threads` threads: mj_multiRay releases the GIL, and the
        scans only read `data`, so a round of 16 scans spreads over the cores."""
        if threads <= 1 or len(body_ids) < 2:
            return [self.scan(data, b) for b in body_ids]
        if self._pool is None or self._pool_threads != threads:
            self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="lidar")
            self._pool_threads = threads
        return list(self._pool.map(lambda b: self.scan(data, b), body_ids))

    def scan_loop(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """`scan` with the per-ray Python loop (benchmark baseline)."""
        return self._cast(scan_python_loop, data, body_id)
