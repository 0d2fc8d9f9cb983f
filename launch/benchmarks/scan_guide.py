"""Time the scan guide against the algorithm it replaced (the reference, kept here verbatim but for
the names, with the seeded scenes that tests/agent/test_scan_guide_speed.py also uses), per call, old
and new interleaved on the same inputs, and check that they agree bit for bit.

    python launch/bench.py scan-guide                   # a seeded synthetic flight (scan_memory)
    python launch/bench.py scan-guide --calls FILE.pkl  # recorded _guide calls

FILE.pkl: a pickled list of (points, goal_rel, sensing_range, config, prefer, blocked, output), output
what _guide returned when recorded (compared too). Prints figures only; a dev tool, not a test."""

from __future__ import annotations

import argparse
import itertools
import pickle
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

import agent.scan_guide as sg
from agent.scan_guide import ScanGuideConfig

R = 4.0


# ---------------------------------------------------------------------------------------------
# The reference: agent/scan_guide.py's _guide and ScanGuide memory as they were before the speed-up,
# copied verbatim but for the names.


def ref_grid(cells_per_side: int, resolution: float) -> tuple[np.ndarray, ...]:
    half = cells_per_side // 2
    ticks = (np.arange(cells_per_side) - half) * resolution
    centres = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    shape = (cells_per_side,) * 3
    idx = np.arange(cells_per_side**3).reshape(shape)
    src, dst, length = [], [], []
    for off in itertools.product((-1, 0, 1), repeat=3):
        if off <= (0, 0, 0):
            continue  # one direction of each neighbour pair
        a = idx[tuple(slice(max(0, -o), cells_per_side - max(0, o)) for o in off)].reshape(-1)
        b = idx[tuple(slice(max(0, o), cells_per_side - max(0, -o)) for o in off)].reshape(-1)
        src.append(a)
        dst.append(b)
        length.append(np.full(a.size, resolution * float(np.linalg.norm(off))))
    ijk = np.stack(np.unravel_index(np.arange(cells_per_side**3), shape), axis=1)
    surface = np.any((ijk == 0) | (ijk == cells_per_side - 1), axis=1)
    return centres, np.concatenate(src), np.concatenate(dst), np.concatenate(length), surface


_REF_GRIDS: dict[tuple[int, float], tuple[np.ndarray, ...]] = {}


def ref_path_prefix(start, path, length):
    out, prev, walked = [], np.asarray(start, float), 0.0
    for point in path:
        step = float(np.linalg.norm(point - prev))
        if walked + step >= length:
            out.append(prev + (point - prev) * ((length - walked) / max(step, 1e-12)))
            break
        walked += step
        out.append(point)
        prev = point
    return np.array(out).reshape(-1, 3)


def ref_segments_clear(tree, a, targets, keep, skip_m=0.0):
    if keep <= 0 or len(targets) == 0:
        return np.ones(len(targets), bool)
    length = float(np.linalg.norm(targets - a, axis=1).max())
    steps = max(2, int(np.ceil(length / 0.1)) + 1)
    u = np.linspace(0.0, 1.0, steps)[1:]
    samples = a + u[None, :, None] * (targets - a)[:, None, :]
    if skip_m > 0:  # move the samples near `a` out of the way: far from everything
        near = np.linalg.norm(samples - a, axis=-1) <= skip_m
        samples[near] = 1e6
    d = tree.query(samples.reshape(-1, 3), distance_upper_bound=keep)[0].reshape(len(targets), -1)
    return ~np.isfinite(d).any(axis=1)  # finite: a point nearer than `keep`


def ref_guide(points, goal_rel, sensing_range, config, prefer=None, blocked=None):
    goal = np.asarray(goal_rel, float).reshape(3)
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    dist_goal = float(np.linalg.norm(goal))
    straight = goal * min(1.0, sensing_range / max(dist_goal, 1e-12))
    if len(pts) == 0:
        return straight, None
    tree = cKDTree(pts)
    d0 = float(tree.query(np.zeros(3))[0])
    keep = min(config.clearance_m, d0) - 1e-3
    view = config.clearance_m + 0.5 * config.resolution_m

    def in_sight(targets):
        return ref_segments_clear(tree, np.zeros(3), targets, keep) & ref_segments_clear(
            tree, np.zeros(3), targets, view, skip_m=0.5
        )

    if in_sight(straight[None])[0]:
        return straight, None

    res = config.resolution_m
    n = 2 * int(np.ceil(sensing_range / res)) + 3
    if (n, res) not in _REF_GRIDS:
        _REF_GRIDS[n, res] = ref_grid(n, res)
    centres, src, dst, length, surface = _REF_GRIDS[n, res]
    gap = tree.query(centres, distance_upper_bound=config.clearance_m + 0.5 * res)[0]
    free = ~np.isfinite(gap)
    if blocked is not None and len(blocked):
        near = cKDTree(blocked).query(centres, distance_upper_bound=config.block_radius_m)[0]
        spared = (np.linalg.norm(centres, axis=1) <= 0.75) | (np.linalg.norm(centres - goal, axis=1) <= 1.0)
        free &= ~np.isfinite(near) | spared
    start = len(centres) // 2
    free[start] = False
    ok = free[src] & free[dst]
    first = np.flatnonzero(free & (np.linalg.norm(centres, axis=1) <= 1.0))
    first = first[ref_segments_clear(tree, np.zeros(3), centres[first], keep)]
    graph = csr_matrix(
        (
            np.concatenate([length[ok], np.linalg.norm(centres[first], axis=1)]),
            (np.concatenate([src[ok], np.full(first.size, start)]), np.concatenate([dst[ok], first])),
        ),
        shape=(len(centres),) * 2,
    )
    cost, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)

    exits = np.flatnonzero(surface & np.isfinite(cost))
    to_goal = cost[exits] + np.linalg.norm(centres[exits] - goal, axis=1)
    half_span = (n // 2) * res
    if np.all(np.abs(goal) <= half_span):
        goal_cell = int(np.ravel_multi_index(tuple(np.round(goal / res).astype(int) + n // 2), (n,) * 3))
        if np.isfinite(cost[goal_cell]):
            exits = np.append(exits, goal_cell)
            to_goal = np.append(to_goal, cost[goal_cell] + float(np.linalg.norm(centres[goal_cell] - goal)))
    if exits.size == 0:
        return straight, None
    if prefer is not None:
        to_goal = to_goal + config.keep_route * np.linalg.norm(centres[exits] - prefer, axis=1)
    cell = int(exits[np.argmin(to_goal)])
    exit_cell = centres[cell].copy()
    path = [goal]
    while cell != start and cell >= 0:
        path.append(centres[cell])
        cell = int(pred[cell])
    path.reverse()

    targets = ref_path_prefix(np.zeros(3), path, sensing_range)
    seen = in_sight(targets)
    if blocked is not None and len(blocked):
        seen &= ref_segments_clear(cKDTree(blocked), np.zeros(3), targets, config.block_radius_m, skip_m=0.75)
    return (targets[int(np.flatnonzero(seen)[-1])] if seen.any() else targets[0]), exit_cell


class RefScanGuide:
    """ScanGuide as it was: __call__ and the dict-based _remember, over ref_guide."""

    def __init__(self, sensing_range: float, config: ScanGuideConfig) -> None:
        self.sensing_range = float(sensing_range)
        self.config = config
        self.reset()

    def __call__(self, points, goal_rel):
        c = self.config
        goal = np.asarray(goal_rel, float).reshape(3)
        distance = float(np.linalg.norm(goal))
        if distance < self._best - c.stuck_progress_m:
            self._best, self._since = distance, 0
        else:
            self._since += 1
        if self._since >= c.stuck_calls and self._target_from_goal is not None:
            target = self._target_from_goal + goal
            length = float(np.linalg.norm(target))
            route = (
                target
                * np.linspace(min(0.5 / max(length, 1e-9), 1.0), 1.0, max(2, int(length / 0.5)))[:, None]
            )
            self._blocked = [*self._blocked, route - goal][-c.max_blocked :]
            self.blocks += 1
            self._best, self._since = distance, 0
        prefer = None if self._exit_from_goal is None else self._exit_from_goal + goal
        blocked = np.vstack([np.zeros((0, 3)), *self._blocked]) + goal
        points = self._remember(points, goal)
        self.last_points = points
        target, exit_cell = ref_guide(points, goal, self.sensing_range, c, prefer, blocked)
        self._exit_from_goal = None if exit_cell is None else exit_cell - goal
        self._target_from_goal = target - goal
        return target

    def _remember(self, points, goal):
        c = self.config
        pts = np.asarray(points, float).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if c.memory_calls <= 0:
            return pts
        self._tick += 1
        keys = np.unique(np.floor((pts - goal) / c.memory_voxel_m).astype(np.int64), axis=0)
        for key in map(tuple, keys):
            hits, _ = self._voxels.get(key, (0, 0))
            self._voxels[key] = (hits + 1, self._tick)
        oldest = self._tick - c.memory_calls
        self._voxels = {k: v for k, v in self._voxels.items() if v[1] > oldest}
        kept = [k for k, (hits, last) in self._voxels.items() if hits >= c.memory_hits and last != self._tick]
        if not kept:
            return pts
        remembered = (np.array(kept, float) + 0.5) * c.memory_voxel_m + goal
        reach = self.sensing_range + 2 * c.resolution_m + c.clearance_m
        remembered = remembered[np.all(np.abs(remembered) <= reach, axis=1)]
        return np.vstack([pts, remembered])

    def reset(self):
        self._voxels = {}
        self._tick = 0
        self._exit_from_goal = None
        self._target_from_goal = None
        self._blocked = []
        self._best, self._since = np.inf, 0
        self.blocks = 0


# ---------------------------------------------------------------------------------------------
# Seeded scenes: vertical trunks (what the forest scenes hold), scanned from a drone on the side
# facing it, within the sensing range; now and then a few returns of a passing drone.


def forest(seed: int, n_trunks: int = 60, extent: float = 24.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-extent / 2, extent / 2, (n_trunks, 2)), rng.uniform(0.15, 0.6, n_trunks)


def scan(trunks, position, rng, sensing_range: float = R, density: float = 12.0) -> np.ndarray:
    """(m, 3) returns, ego frame (offsets from `position`): about as many as the recorded forest
    flights hold (1000-2000 with the memory's)."""
    centres, radii = trunks
    rel = centres - position[:2]
    out = [np.zeros((0, 3))]
    for (cx, cy), r in zip(rel, radii, strict=True):
        if np.hypot(cx, cy) - r > sensing_range:
            continue
        count = int(density * np.pi * r * 2 * sensing_range)
        angle = np.arctan2(-cy, -cx) + rng.uniform(-np.pi / 2, np.pi / 2, count)
        z = rng.uniform(-sensing_range, sensing_range, count)
        out.append(np.stack([cx + r * np.cos(angle), cy + r * np.sin(angle), z], axis=1))
    if rng.random() < 0.2:  # a drone flying past
        out.append(rng.uniform(-3, 3, 3) + rng.normal(0, 0.1, (int(rng.integers(5, 40)), 3)))
    pts = np.vstack(out)
    return pts[np.linalg.norm(pts, axis=1) <= sensing_range]


def random_calls(seed: int, count: int):
    """_guide inputs (points, goal, sensing_range, config, prefer, blocked) from random places."""
    rng = np.random.default_rng(seed)
    trunks = forest(seed)
    calls = []
    for k in range(count):
        position = np.append(rng.uniform(-10, 10, 2), rng.uniform(-1, 1))
        goal = rng.normal(0, 1, 3) * rng.choice([2.0, 5.0, 15.0])  # some inside the grid
        points = scan(trunks, position, rng)
        if k % 17 == 0:
            points = points[:0]
        if k % 13 == 0:  # a wall in the way: the grid search every time
            along = goal[:2] / max(np.linalg.norm(goal[:2]), 1e-9)
            s = rng.uniform(-1.5, 1.5, 400)
            points = np.vstack(
                [
                    points,
                    np.stack(
                        [
                            1.5 * along[0] - s * along[1],
                            1.5 * along[1] + s * along[0],
                            rng.uniform(-3, 3, 400),
                        ],
                        axis=1,
                    ),
                ]
            )
        prefer = rng.uniform(-4.5, 4.5, 3) if rng.random() < 0.5 else None
        blocked = None
        if rng.random() < 0.3:
            blocked = np.vstack(
                [
                    np.linspace(0.5, 1.0, 6)[:, None] * rng.uniform(-4, 4, 3)
                    for _ in range(int(rng.integers(1, 4)))
                ]
            )
        config = ScanGuideConfig(clearance_m=[0.6, 0.3, 0.5][k % 3])
        calls.append((points, goal, R, config, prefer, blocked))
    return calls


def timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - start) * 1e3


def report(name: str, old: list[float], new: list[float]) -> None:
    old_ms, new_ms = np.asarray(old), np.asarray(new)
    print(f"{name}: {len(old_ms)} calls")
    print(f"  {'':8}{'p50':>9}{'p99':>9}{'mean':>9}  (ms)")
    for label, t in (("old", old_ms), ("new", new_ms)):
        print(f"  {label:8}{np.median(t):9.3f}{np.percentile(t, 99):9.3f}{t.mean():9.3f}")
    p50, mean = np.median(old_ms) / np.median(new_ms), old_ms.mean() / new_ms.mean()
    print(f"  old/new: p50 {p50:.2f}x, mean {mean:.2f}x")


def same(a, b) -> bool:
    """Same target and exit cell (the new _guide's third element, its route's clearance, aside)."""
    (ta, ea), (tb, eb) = a[:2], b[:2]
    return np.array_equal(ta, tb) and (ea is None) == (eb is None) and (ea is None or np.array_equal(ea, eb))


def bench_calls(ref: ModuleType, calls: list, name: str) -> None:
    """Each call through the reference and the new _guide, alternating which runs first."""
    old, new, identical, recorded, searched = [], [], 0, 0, 0
    for k, (points, goal, sensing_range, config, prefer, blocked, *output) in enumerate(calls):
        args = (points, goal, sensing_range, config, prefer, blocked)
        if k % 2:
            a, t_old = timed(ref.ref_guide, *args)
            b, t_new = timed(sg._guide, *args)
        else:
            b, t_new = timed(sg._guide, *args)
            a, t_old = timed(ref.ref_guide, *args)
        old.append(t_old)
        new.append(t_new)
        identical += same(a, b)
        recorded += bool(output) and same(b, output[0])
        searched += b[1] is not None
    report(f"{name} (_guide; grid searched in {searched})", old, new)
    print(f"  identical to the reference: {identical}/{len(calls)}", end="")
    print(f", to the recorded output: {recorded}/{len(calls)}" if calls and len(calls[0]) > 6 else "")


def bench_flight(ref: ModuleType, seed: int, ticks: int) -> list:
    """A drone flown by guide_for("scan_memory") through a seeded forest, the reference ScanGuide
    fed the same scans: whole ticks (memory and guide) timed, then the memory alone on the same
    scans. Returns the _guide calls the flight made."""
    guide = sg.guide_for("scan_memory", ref.R)
    old_guide = ref.RefScanGuide(ref.R, guide.config)
    rng = np.random.default_rng(seed)
    trunks = ref.forest(seed, n_trunks=90, extent=16.0)
    position, goal = np.array([-9.0, -9.0, 0.0]), np.array([9.0, 8.0, 0.5])
    old, new, identical, scans, calls = [], [], 0, [], []
    for tick in range(ticks):
        points = ref.scan(trunks, position, rng)
        offset = goal - position
        if tick % 2:
            expected, t_old = timed(old_guide, points, offset)
            target, t_new = timed(guide, points, offset)
        else:
            target, t_new = timed(guide, points, offset)
            expected, t_old = timed(old_guide, points, offset)
        old.append(t_old)
        new.append(t_new)
        identical += np.array_equal(target, expected)
        scans.append((points, offset))
        calls.append((old_guide.last_points, offset, ref.R, guide.config, None, None))
        position = position + 0.12 * target / max(np.linalg.norm(target), 1e-9)
    report(f"synthetic flight, seed {seed} (whole ScanGuide ticks, memory included)", old, new)
    print(f"  identical targets: {identical}/{ticks}")
    memory, old_memory = sg.guide_for("scan_memory", ref.R), ref.RefScanGuide(ref.R, guide.config)
    old, new, identical = [], [], 0
    for points, offset in scans:
        expected, t_old = timed(old_memory._remember, points, offset)
        remembered, t_new = timed(memory._remember, points, offset)
        old.append(t_old)
        new.append(t_new)
        identical += np.array_equal(remembered, expected)
    report("ScanGuide._remember alone, the same scans", old, new)
    print(f"  identical points: {identical}/{len(scans)}")
    return calls


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="launch/bench.py scan-guide",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--calls", type=Path, help="a pickle of recorded _guide calls")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ticks", type=int, default=300, help="synthetic flight length")
    parser.add_argument("--every", type=int, default=1, help="replay every n-th recorded call")
    args = parser.parse_args(argv)
    ref = sys.modules[__name__]
    if args.calls is not None:
        with open(args.calls, "rb") as f:
            calls = pickle.load(f)[:: args.every]
        bench_calls(ref, calls, str(args.calls))
        return
    calls = bench_flight(ref, args.seed, args.ticks)
    bench_calls(ref, calls, "the flight's _guide calls")
    bench_calls(ref, ref.random_calls(args.seed, 200), "random seeded calls")
