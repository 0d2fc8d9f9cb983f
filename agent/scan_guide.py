"""The scan guide: where to head next, from the drone's own scan only. A shortest path to the goal
over a small grid centred on the drone whose cells near a scanned point are blocked; the local goal
is the farthest point within R metres of that path the drone sees in a straight line.

Why: a planner aimed straight at the goal parks in front of the first trunk in its way (a local
minimum of its 1 s horizon), and the data-collection expert does not aim there: it follows a guide
around the static obstacles within R (agent/planners/expert.py, scope "sensed"). This is the same
kind of guide, built from the points the learner senses instead of the exact obstacles, so the goal
the network is given (PolicyConfig.goal_source "scan_guide") points where the expert's labels go.

Memoryless by design: the local goal is a function of (scan, goal offset) alone, so the training
features can be computed again from any stored sample and agree with what the runtime computes.
Unknown space (beyond R, behind what the scan hit) counts as free; the cost beyond the grid is the
straight distance to the goal. Guidance only: keeping clear is the corridor's and the QP's job.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

# What a planner's goal points at: "straight" (the goal projected onto the R-sphere, the paper's goal
# feature), "scan_guide" (ScanGuide below, one per drone) or "scan_memory" (the same guide over the
# returns of the last MEMORY_CALLS ticks too, ScanGuideConfig.memory_calls).
GOAL_SOURCES = ("straight", "scan_guide", "scan_memory")
# 3 s at 15 Hz. Measured with `direct` aimed along the guide in the scan corridor (0.3 m, share 0.5),
# forest-d10-n8 test seeds 0-19: memoryless 12/20 missions, 148/160 drones; 45 ticks 19/20, 158/160.
MEMORY_CALLS = 45


@dataclass(frozen=True)
class ScanGuideConfig:
    """clearance_m: what the path keeps from every scanned point; cells get half a cell more, so a
    straight move between free cells keeps about the clearance too. The default is the standoff the
    learned planner's default scan corridor enforces (0.3 m clearance at share 0.5: 0.6 m from a
    static return). Measured on forest-d10-n8 seeds 0-9 with `direct` inside that corridor: 0.3
    reached 40/72 drones (seed 4 aside), 0.6 reached 47/72, no collision either way; with 0.3 the
    guide keeps pointing through gaps the corridor will not let the drone into.
    resolution_m: the cell size. The grid spans R + one cell each way.
    keep_route: ScanGuide's hysteresis, metres of extra path accepted per metre between a route's
    exit from the grid and the last tick's: without it a drone facing a trunk square on flips
    between its two sides and dithers in front of it. Measured with `direct` in the default
    corridor, forest-d10-n8 seeds 1-4: 14/32 drones reached memoryless, 24/32 with 1.0.
    stuck_calls, stuck_progress_m, block_radius_m: a drone whose distance to its goal has not
    improved on its best by stuck_progress_m for stuck_calls ticks (4 s at 15 Hz) is in a pocket
    larger than what the grid sees; the guide then blocks the cells within block_radius_m of the
    route it was on (the line to its target) for the rest of the flight, as the expert's guide blocks
    a route it is stuck on (agent/planners/expert.py); max_blocked routes are remembered.
    memory_calls, memory_voxel_m, memory_hits: the point memory (0 calls: none). The grid also
    blocks the cells near returns of the last memory_calls ticks that are out of this tick's sight
    (behind a trunk, or passed): voxels of memory_voxel_m hit in at least memory_hits ticks, so a
    drone flying through leaves no trail, while a trunk or a trefoil's swept region is kept. Why:
    a memoryless grid forgets a trunk the moment another one hides it, and the route it picks
    swings with each tick's occlusions."""

    clearance_m: float = 0.6
    resolution_m: float = 0.5
    keep_route: float = 1.0
    stuck_calls: int = 60
    stuck_progress_m: float = 0.5
    block_radius_m: float = 1.0
    max_blocked: int = 16
    memory_calls: int = 0
    memory_voxel_m: float = 0.2
    memory_hits: int = 3

    def __post_init__(self) -> None:
        for name in ("clearance_m", "resolution_m", "memory_voxel_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ScanGuideConfig.{name} must be positive metres, got {value}")
        if int(self.memory_calls) < 0:
            raise ValueError(f"ScanGuideConfig.memory_calls must be >= 0, got {self.memory_calls}")
        for name in ("keep_route", "stuck_progress_m", "block_radius_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ScanGuideConfig.{name} must be >= 0, got {value}")
        for name in ("stuck_calls", "max_blocked", "memory_hits"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ScanGuideConfig.{name} must be >= 1, got {getattr(self, name)}")


@lru_cache(maxsize=4)
def _grid(cells_per_side: int, resolution: float) -> tuple[np.ndarray, ...]:
    """Cell centres (C, 3) of a cube grid centred on the origin, the 26-connected edges of the full
    grid as (src, dst, length), and which cells lie on its surface."""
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


class ScanGuide:
    """One drone's guide over time, called once per tick: scan_local_goal plus two memories. The
    hysteresis of `config.keep_route` remembers the last route's exit; the stuck check blocks where
    the drone was heading when it made no headway. Both are kept as offsets from the goal (world
    points minus the goal: goal and targets are ego-frame vectors, so no position is needed)."""

    def __init__(self, sensing_range: float, config: ScanGuideConfig = ScanGuideConfig()) -> None:
        self.sensing_range = float(sensing_range)
        self.config = config
        self.reset()

    def __call__(self, points: np.ndarray, goal_rel: np.ndarray) -> np.ndarray:
        c = self.config
        goal = np.asarray(goal_rel, float).reshape(3)
        distance = float(np.linalg.norm(goal))
        if distance < self._best - c.stuck_progress_m:
            self._best, self._since = distance, 0
        else:
            self._since += 1
        if self._since >= c.stuck_calls and self._target_from_goal is not None:
            # The route it was on: the straight line to its target (the target is in sight), from
            # half a metre ahead, sampled every half metre.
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
        target, exit_cell = _guide(points, goal, self.sensing_range, c, prefer, blocked)
        self._exit_from_goal = None if exit_cell is None else exit_cell - goal
        self._target_from_goal = target - goal
        return target

    def aim(self, points: np.ndarray, goal_rel: np.ndarray) -> np.ndarray:
        """The guide's direction at the full reach: this tick's target (__call__) stretched to
        min(R, |goal|). The target is the farthest point in sight along the path, often only a metre
        or two away (median 1.22 m on round-0 states), and a plan ramped to it crawls; aimed this
        way the straight line in the corridor went from 7/20 to 12/20 missions on forest-d10-n8's
        test seeds (docs/NOTES.md, issue 9, fifth session). What every consumer of the guide uses:
        `direct`, the network's goal feature and the expert that labels for it."""
        goal = np.asarray(goal_rel, float).reshape(3)
        target = self(points, goal)
        length = float(np.linalg.norm(target))
        if length <= 1e-9:
            return target
        return target * (min(self.sensing_range, float(np.linalg.norm(goal))) / length)

    def _remember(self, points: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """This tick's returns plus the remembered voxels' centres within the grid's reach (ego
        frame). Voxels are keyed in the goal's frame (world axes, origin at the goal), which stays
        fixed while the drone moves."""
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
        # Hit this tick (last == now): in this tick's returns already.
        kept = [k for k, (hits, last) in self._voxels.items() if hits >= c.memory_hits and last != self._tick]
        if not kept:
            return pts
        remembered = (np.array(kept, float) + 0.5) * c.memory_voxel_m + goal
        reach = self.sensing_range + 2 * c.resolution_m + c.clearance_m
        remembered = remembered[np.all(np.abs(remembered) <= reach, axis=1)]
        return np.vstack([pts, remembered])

    def reset(self) -> None:
        """Forget everything (a new flight)."""
        self._voxels: dict[tuple[int, int, int], tuple[int, int]] = {}  # key -> (ticks hit, last tick hit)
        self._tick = 0
        self._exit_from_goal: np.ndarray | None = None
        self._target_from_goal: np.ndarray | None = None
        self._blocked: list[np.ndarray] = []  # per blocked route, (k, 3) points minus the goal
        self._best, self._since = np.inf, 0
        self.blocks = 0  # routes blocked so far (a diagnostic)


def guide_for(goal_source: str, sensing_range: float, clearance_m: float | None = None) -> ScanGuide | None:
    """The guide a goal source names (None for "straight"); clearance_m: the path's standoff
    (default ScanGuideConfig's). ValueError for an unknown source."""
    if goal_source not in GOAL_SOURCES:
        raise ValueError(f"goal_source must be one of {', '.join(GOAL_SOURCES)}, got {goal_source!r}")
    if goal_source == "straight":
        return None
    config = ScanGuideConfig(memory_calls=MEMORY_CALLS if goal_source == "scan_memory" else 0)
    if clearance_m is not None:
        config = dataclasses.replace(config, clearance_m=clearance_m)
    return ScanGuide(sensing_range, config)


def scan_local_goal(
    points: np.ndarray,
    goal_rel: np.ndarray,
    sensing_range: float,
    config: ScanGuideConfig = ScanGuideConfig(),
) -> np.ndarray:
    """The guide's local goal (3,), ego frame (world axes, origin at the drone), at most
    `sensing_range` from the drone, memoryless (ScanGuide adds the hysteresis). `points`: the scan's
    returns, (m, 3) offsets from the drone (non-finite ones are ignored); `goal_rel`: goal -
    position. With no return in the way this is the goal projected onto the sensing sphere, exactly
    as the straight goal feature."""
    return _guide(points, np.asarray(goal_rel, float).reshape(3), sensing_range, config)[0]


def _guide(
    points: np.ndarray,
    goal_rel: np.ndarray,
    sensing_range: float,
    config: ScanGuideConfig,
    prefer: np.ndarray | None = None,
    blocked: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(local goal, the chosen route's exit cell or None when the straight line is clear). prefer:
    the last exit (ego frame) for the hysteresis; blocked (B, 3): ego points whose surroundings the
    path must avoid, except near the drone and the goal."""
    goal = np.asarray(goal_rel, float).reshape(3)
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    dist_goal = float(np.linalg.norm(goal))
    straight = goal * min(1.0, sensing_range / max(dist_goal, 1e-12))
    if len(pts) == 0:
        return straight, None
    tree = cKDTree(pts)
    d0 = float(tree.query(np.zeros(3))[0])
    # A drone already closer than the clearance (the planner's reliefs allow it) only needs a path
    # that gets no closer than it is.
    keep = min(config.clearance_m, d0) - 1e-3
    # What a straight line to a target must keep beyond its first half metre: the grid's own
    # standoff. At the bare clearance the corridor lets the drone creep along a trunk at best (at
    # share 0.5 a return 0.6 m away leaves it no room at all), and it parks there.
    view = config.clearance_m + 0.5 * config.resolution_m

    def in_sight(targets: np.ndarray) -> np.ndarray:
        return _segments_clear(tree, np.zeros(3), targets, keep) & _segments_clear(
            tree, np.zeros(3), targets, view, skip_m=0.5
        )

    if in_sight(straight[None])[0]:
        return straight, None

    res = config.resolution_m
    n = 2 * int(np.ceil(sensing_range / res)) + 3  # R + one cell each way, odd: the drone is a centre
    centres, src, dst, length, surface = _grid(n, res)
    gap = tree.query(centres, distance_upper_bound=config.clearance_m + 0.5 * res)[0]
    free = ~np.isfinite(gap)
    if blocked is not None and len(blocked):
        near = cKDTree(blocked).query(centres, distance_upper_bound=config.block_radius_m)[0]
        spared = (np.linalg.norm(centres, axis=1) <= 0.75) | (np.linalg.norm(centres - goal, axis=1) <= 1.0)
        free &= ~np.isfinite(near) | spared
    start = len(centres) // 2
    free[start] = False  # the drone joins the grid only through the cells below
    ok = free[src] & free[dst]
    # The drone's first step: to each free cell within 1 m it sees with the clearance (so never
    # through the thin wall of returns a drone closer than the clearance may face).
    first = np.flatnonzero(free & (np.linalg.norm(centres, axis=1) <= 1.0))
    first = first[_segments_clear(tree, np.zeros(3), centres[first], keep)]
    graph = csr_matrix(
        (
            np.concatenate([length[ok], np.linalg.norm(centres[first], axis=1)]),
            (np.concatenate([src[ok], np.full(first.size, start)]), np.concatenate([dst[ok], first])),
        ),
        shape=(len(centres),) * 2,
    )
    cost, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)

    # Where the path leaves the known grid: a surface cell (then straight to the goal through
    # unknown space), or the goal's own cell when the goal lies inside the grid.
    exits = np.flatnonzero(surface & np.isfinite(cost))
    to_goal = cost[exits] + np.linalg.norm(centres[exits] - goal, axis=1)
    half_span = (n // 2) * res
    if np.all(np.abs(goal) <= half_span):
        goal_cell = int(np.ravel_multi_index(tuple(np.round(goal / res).astype(int) + n // 2), (n,) * 3))
        if np.isfinite(cost[goal_cell]):
            exits = np.append(exits, goal_cell)
            to_goal = np.append(to_goal, cost[goal_cell] + float(np.linalg.norm(centres[goal_cell] - goal)))
    if exits.size == 0:
        return straight, None  # boxed in: nothing better to say than the goal's direction
    if prefer is not None:
        to_goal = to_goal + config.keep_route * np.linalg.norm(centres[exits] - prefer, axis=1)
    cell = int(exits[np.argmin(to_goal)])
    exit_cell = centres[cell].copy()
    path = [goal]
    while cell != start and cell >= 0:
        path.append(centres[cell])
        cell = int(pred[cell])
    path.reverse()  # from the drone's first step to the exit, then the goal

    targets = path_prefix(np.zeros(3), path, sensing_range)
    seen = in_sight(targets)
    if blocked is not None and len(blocked):
        # Nor straight through a blocked route (the path went round it; the shortcut must too).
        seen &= _segments_clear(cKDTree(blocked), np.zeros(3), targets, config.block_radius_m, skip_m=0.75)
    return (targets[int(np.flatnonzero(seen)[-1])] if seen.any() else targets[0]), exit_cell


def path_prefix(start: np.ndarray, path: list[np.ndarray], length: float) -> np.ndarray:
    """(K, 3) the points of the polyline start -> path[0] -> path[1] ... up to `length` of arc, the
    last one interpolated at exactly that length when the path is longer (start itself excluded)."""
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


def _segments_clear(
    tree: cKDTree, a: np.ndarray, targets: np.ndarray, keep: float, skip_m: float = 0.0
) -> np.ndarray:
    """(C,) for each segment a -> targets[c]: does it stay `keep` from every point (sampled every
    10 cm, those within skip_m of `a` not checked)?"""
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
