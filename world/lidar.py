"""360-degree LiDAR by ray casting: one `mujoco.mj_multiRay` call per drone per scan, the drone's own
body excluded, range R, at most `max_points` hits returned as float32 world-frame offsets from the
drone. `scan_python_loop` (one `mj_ray` per ray, on the world's own model) is the reference the fast
path is tested and benchmarked against.

Pattern: a Fibonacci sphere of `n_rays` directions (default 1504), fixed in the drone's body frame and
rotated by its attitude: near-uniform over the full sphere (about 0.09 rad between neighbouring rays,
so 0.37 m apart at 4 m), with no pole clustering as in elevation x azimuth rings. When more rays hit
than `max_points`, the nearest hits are kept (they matter most for safety), ties by ray order.
Visible: obstacles (group 0) and other drones' hulls (group 1, their bounding spheres of radius d);
visual geoms (group 2) are not.

Speed: the casts run on a `RayScene`, a model of the LiDAR's own holding only the visible geoms, all
on the world body, with long trunks and pillars cut into segments; its poses are copied from the world
each round. Why (measured, 16 drones x 1504 rays, default forest, one thread; `launch/bench.py --only
lidar`): mj_multiRay culls geoms by range and by bounding angles only on bodies with a bounding-volume
hierarchy, which MuJoCo builds only from geoms with a contype or conaffinity bit (the world's geoms
have none: no contacts wanted), so on the world's model every ray is tested against every geom; its
per-body test runs once per ray and body (38 dynamic obstacles and 16 drones are bodies); and its
angular culling widens each geom's window by atan(largest half-size / distance), which for a 9 m
trunk is no culling at all. Each scratch `MjData` serves one thread: mj_multiRay takes its work
arrays from `data`'s stack, so two threads must never cast on one `MjData`.
"""

from __future__ import annotations

import math
import queue
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from world.model import GROUP_HULL, GROUP_OBSTACLE

DEFAULT_RAYS = 1504
LIDAR_GEOMGROUP = np.zeros(6, dtype=np.uint8)
LIDAR_GEOMGROUP[[GROUP_OBSTACLE, GROUP_HULL]] = 1

# A segment's half-length: shorter segments narrow each one's angular window but add geoms that every
# ray loops over; 3-4 m was fastest on the default forest (the range is 4 m).
SEGMENT_HALF_LENGTH = 3.0
# MuJoCo builds a body's bounding-volume hierarchy only from geoms with a contype or conaffinity bit;
# conaffinity stays 0, so the scene can never make a contact.
_BVH_CONTYPE = 1
_BLIND_GROUP = 5  # the bound markers' group: never in a LiDAR geomgroup
_MARKER_REACH = 1.0e4  # m: the markers' distance from the origin along each axis
_FAR = 1.0e9  # m: where a scan parks the scanning drone's own geoms (beyond any cutoff)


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
    dist = _multiray(model, data, origin, directions, body_exclude, max_range, geomgroup)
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


def geom_pieces(geom_type: int, size: np.ndarray, max_half: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(offset in the geom's frame, size) of the pieces whose union is the geom: cylinders and capsules
    cut along their axis, boxes along each long side; other shapes whole."""
    size = np.asarray(size, dtype=float)
    if geom_type in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE) and size[1] > max_half:
        k = math.ceil(size[1] / max_half)
        half = size[1] / k
        return [
            (np.array([0.0, 0.0, -size[1] + half * (2 * j + 1)]), np.array([size[0], half, 0.0]))
            for j in range(k)
        ]
    if geom_type == mujoco.mjtGeom.mjGEOM_BOX and size.max() > max_half:
        counts = [math.ceil(h / max_half) for h in size]
        halves = size / counts
        grids = [
            [-h + hh * (2 * j + 1) for j in range(c)] for h, hh, c in zip(size, halves, counts, strict=True)
        ]
        return [(np.array([x, y, z]), halves.copy()) for x in grids[0] for y in grids[1] for z in grids[2]]
    return [(np.zeros(3), size.copy())]


class RayScene:
    """The LiDAR-visible geoms of a world model (groups with a 1 in `geomgroup` when it is built),
    copied into a model of their own: every piece on the world body, so that mj_multiRay culls them
    one by one. `sync` copies the world's current poses, groups and alphas (a wreck's hull leaving the
    LiDAR's groups leaves the scene too) into the scratch datas that `cast` reads.

    The world body's bounding volume is fixed when the scene compiles, while pieces move with their
    drones and obstacles; two LiDAR-blind markers far out make that volume enclose any place a drone
    can be, so mj_multiRay's per-body test never drops a moving piece."""

    def __init__(
        self,
        model: mujoco.MjModel,
        geomgroup: np.ndarray = LIDAR_GEOMGROUP,
        segment_half_length: float = SEGMENT_HALF_LENGTH,
    ) -> None:
        groups = np.clip(model.geom_group, 0, len(geomgroup) - 1)
        visible = np.flatnonzero(np.asarray(geomgroup)[groups] != 0)
        spec = mujoco.MjSpec()
        source, offset = [], []
        for g in visible:
            for off, size in geom_pieces(int(model.geom_type[g]), model.geom_size[g], segment_half_length):
                spec.worldbody.add_geom(
                    type=mujoco.mjtGeom(int(model.geom_type[g])),
                    size=size.tolist(),
                    contype=_BVH_CONTYPE,
                    conaffinity=0,
                )
                source.append(int(g))
                offset.append(off)
        for sign in (-1.0, 1.0):
            spec.worldbody.add_geom(
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[0.01, 0, 0],
                pos=[sign * _MARKER_REACH] * 3,
                group=_BLIND_GROUP,
                rgba=[0, 0, 0, 0],
                contype=_BVH_CONTYPE,
                conaffinity=0,
            )
        self.model = spec.compile()
        self.source = np.array(source, dtype=np.int64)  # (p,) the world geom of each scene piece
        self.offset = np.array(offset, dtype=float).reshape(-1, 3)  # (p, 3) in that geom's frame
        owner = model.geom_bodyid[self.source]
        self._pieces_of_body = {int(b): np.flatnonzero(owner == b) for b in np.unique(owner)}

    @property
    def n_pieces(self) -> int:
        return len(self.source)

    def sync(
        self, world_model: mujoco.MjModel, world_data: mujoco.MjData, targets: list[mujoco.MjData]
    ) -> None:
        """Copy the world's current geom poses (after mj_kinematics), groups and alphas into the
        scene and into each scratch data of `targets`. Call before casting, not while casting."""
        p = self.n_pieces
        xmat = world_data.geom_xmat[self.source].reshape(p, 3, 3)
        xpos = world_data.geom_xpos[self.source] + np.einsum("pij,pj->pi", xmat, self.offset)
        self.model.geom_group[:p] = world_model.geom_group[self.source]
        # mj_multiRay skips invisible geoms (alpha 0, of the material where there is one).
        matid = world_model.geom_matid[self.source]
        alpha = world_model.geom_rgba[self.source, 3].copy()
        alpha[matid >= 0] = world_model.mat_rgba[matid[matid >= 0], 3]
        self.model.geom_rgba[:p, 3] = alpha
        flat_xmat = xmat.reshape(p, 9)
        for data in targets:
            data.geom_xpos[:p] = xpos
            data.geom_xmat[:p] = flat_xmat

    def cast(
        self,
        scratch: mujoco.MjData,
        origin: np.ndarray,
        directions: np.ndarray,
        body_exclude: int,
        max_range: float,
        geomgroup: np.ndarray = LIDAR_GEOMGROUP,
    ) -> np.ndarray:
        """Distances along world-frame unit `directions` (n, 3) from `origin`, -1 for no hit, ignoring
        every piece of world body `body_exclude`: one mj_multiRay call on `scratch` (synced, and used
        by this thread only)."""
        own = self._pieces_of_body.get(int(body_exclude), np.zeros(0, dtype=np.int64))
        parked = scratch.geom_xpos[own].copy()
        scratch.geom_xpos[own] = _FAR  # out of range, so the prepare step drops them
        try:
            return _multiray(self.model, scratch, origin, directions, -1, max_range, geomgroup)
        finally:
            scratch.geom_xpos[own] = parked


def _multiray(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    origin: np.ndarray,
    directions: np.ndarray,
    body_exclude: int,
    max_range: float,
    geomgroup: np.ndarray,
) -> np.ndarray:
    """Distances (n,) of one mj_multiRay call, -1 where a ray hits nothing."""
    n = len(directions)
    geomid = np.empty(n, dtype=np.int32)
    dist = np.empty(n, dtype=np.float64)
    mujoco.mj_multiRay(
        model,
        data,
        np.asarray(origin, dtype=np.float64),
        np.ascontiguousarray(directions, dtype=np.float64).reshape(-1),
        geomgroup,
        1,
        int(body_exclude),
        geomid,
        dist,
        None,
        n,
        float(max_range),
    )  # normal=None must be passed explicitly in MuJoCo 4.0
    return dist


class Lidar:
    """A body-mounted LiDAR shared by all drones of one world model (same pattern, range and cap),
    casting on its `RayScene`."""

    def __init__(
        self,
        model: mujoco.MjModel,
        n_rays: int = DEFAULT_RAYS,
        max_range: float = 4.0,
        max_points: int = 1500,
        segment_half_length: float = SEGMENT_HALF_LENGTH,
    ) -> None:
        self.model = model
        self.body_directions = fibonacci_directions(n_rays)
        self.max_range = float(max_range)
        self.max_points = int(max_points)
        self.scene = RayScene(model, LIDAR_GEOMGROUP, segment_half_length)
        self._scratch = [mujoco.MjData(self.scene.model)]  # one per thread
        self._pool: ThreadPoolExecutor | None = None
        self._pool_threads = 0

    def world_directions(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """The pattern rotated by the body's attitude: (n, 3)."""
        rot = data.xmat[body_id].reshape(3, 3)
        return self.body_directions @ rot.T

    def _scan_synced(self, scratch: mujoco.MjData, data: mujoco.MjData, body_id: int) -> np.ndarray:
        directions = self.world_directions(data, body_id)
        dist = self.scene.cast(scratch, data.xpos[body_id], directions, body_id, self.max_range)
        return _select(directions, dist, self.max_range, self.max_points)

    def scan(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """One drone's scan: (m, 3) float32 world-frame offsets from its centre, m <= max_points.
        Needs mj_kinematics to have run on `data`."""
        self.scene.sync(self.model, data, self._scratch[:1])
        return self._scan_synced(self._scratch[0], data, body_id)

    def scan_many(self, data: mujoco.MjData, body_ids: list[int], threads: int = 2) -> list[np.ndarray]:
        """`scan` for several drones, on `threads` threads, each with its own scratch data:
        mj_multiRay releases the GIL, so a round of 16 scans spreads over the cores."""
        out: list[np.ndarray] = [np.empty((0, 3), np.float32)] * len(body_ids)
        for j, points in self.scan_each(data, body_ids, threads):
            out[j] = points
        return out

    def scan_each(
        self, data: mujoco.MjData, body_ids: list[int], threads: int = 2
    ) -> Iterator[tuple[int, np.ndarray]]:
        """scan_many's scans as each is done: (index into body_ids, points), in the order they finish,
        so that a caller can send one while the next are cast. `data` must not change until the
        iterator is exhausted; an error in a worker is raised here once the others are done."""
        threads = max(1, min(threads, len(body_ids)))
        while len(self._scratch) < threads:
            self._scratch.append(mujoco.MjData(self.scene.model))
        self.scene.sync(self.model, data, self._scratch[:threads])
        if threads == 1:
            for j, b in enumerate(body_ids):
                yield j, self._scan_synced(self._scratch[0], data, b)
            return
        if self._pool is None or self._pool_threads != threads:
            self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="lidar")
            self._pool_threads = threads

        # Each worker, with its own scratch data, takes the next drone as it finishes one: the round
        # stays balanced when one core is slower (another process, the hypervisor).
        pending: queue.SimpleQueue[int] = queue.SimpleQueue()
        for j in range(len(body_ids)):
            pending.put(j)
        done: queue.SimpleQueue[tuple[int, np.ndarray | BaseException]] = queue.SimpleQueue()

        def work(k: int) -> None:
            while True:
                try:
                    j = pending.get_nowait()
                except queue.Empty:
                    return
                try:
                    done.put((j, self._scan_synced(self._scratch[k], data, body_ids[j])))
                except BaseException as err:  # handed to the caller: a lost scan must not hang it
                    done.put((j, err))

        workers = [self._pool.submit(work, k) for k in range(threads)]
        failure: BaseException | None = None
        for _ in range(len(body_ids)):
            j, result = done.get()
            if isinstance(result, BaseException):
                failure = failure or result
            elif failure is None:
                yield j, result
        for worker in workers:
            worker.result()
        if failure is not None:
            raise failure

    def scan_world_model(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """`scan` with one mj_multiRay on the world's own model, without the scene (benchmark)."""
        return self._cast(scan_multiray, data, body_id)

    def scan_loop(self, data: mujoco.MjData, body_id: int) -> np.ndarray:
        """`scan` with the per-ray Python mj_ray loop on the world's own model (reference, baseline)."""
        return self._cast(scan_python_loop, data, body_id)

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
