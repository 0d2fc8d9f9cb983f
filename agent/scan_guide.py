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

Fast and bit-exact: the guide's output is a trained network's input, so the speed-ups below
(_cells_near, _in_sight, the compiled search of agent/guide_kernels.py, the array voxel memory) give
the very same floats as the straightforward version (kept as the reference in
launch/benchmarks/scan_guide.py, which times it against this one: `python launch/bench.py scan-guide`;
tests/agent/test_scan_guide_speed.py, tests/agent/test_guide_kernels.py).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from agent import guide_kernels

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
    swings with each tick's occlusions.
    route_every, route_phase: ScanGuide searches the grid on one call in route_every (those where
    calls since reset + route_phase is a multiple of it, and always on the first) and in between
    returns its last target, the same world point; the memories are kept every call, and a route
    the stuck check has just blocked is searched again at once. Why: CPU. The search is the costly
    part of a guide call and the route changes slowly, so a route searched at a lower rate than the
    local planner runs (as robotics planners commonly do) frees CPU where many drones share a few
    cores; the phase (a drone's id modulo route_every) staggers the drones so that they do not all
    search on the same tick. 1: every call, bit for bit the guide without the option. Runtime only:
    the training features (agent/policy/features.py) search every tick.
    narrow_clearances_m: the clearances tried, in order, when no route leaves the grid at clearance_m
    (a passage narrower than the standoff: a closed corridor's pillars); the first at which a route
    exists is this tick's (ScanGuide.route_clearance_m says which, so that the planner's scan corridor
    can claim as much room as the route needs), and so is a narrower route that is narrow_saving_m
    shorter than the wider one (unknown space counts as free, so in a closed passage the wide route
    often heads for the unseen parts of its walls). Empty: bit for bit the guide without the option.
    memory_exact: the memory keeps one return of each voxel (its last) instead of the voxel's centre,
    which lies up to 0.17 m (half a 0.2 m voxel's diagonal) from the return it stands for: enough to
    close a passage routed at a narrow clearance. Measured with `direct` and narrow passages on the
    closed corridor (corridor-d10-n8), seed 1013: a drone boxed in at every clearance by remembered
    centres for 45 s had a 0.3 m route on this tick's returns alone; with exact memory it reached.
    guide_for turns it on with a narrow ladder."""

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
    memory_exact: bool = False
    route_every: int = 1
    route_phase: int = 0
    narrow_clearances_m: tuple[float, ...] = ()
    narrow_saving_m: float = 2.0
    narrow_resolution_m: float = 0.25

    def __post_init__(self) -> None:
        for name in ("clearance_m", "resolution_m", "memory_voxel_m", "narrow_resolution_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ScanGuideConfig.{name} must be positive metres, got {value}")
        if int(self.memory_calls) < 0:
            raise ValueError(f"ScanGuideConfig.memory_calls must be >= 0, got {self.memory_calls}")
        for name in ("keep_route", "stuck_progress_m", "block_radius_m", "narrow_saving_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ScanGuideConfig.{name} must be >= 0, got {value}")
        for name in ("stuck_calls", "max_blocked", "memory_hits", "route_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ScanGuideConfig.{name} must be >= 1, got {getattr(self, name)}")
        if int(self.route_phase) < 0:
            raise ValueError(f"ScanGuideConfig.route_phase must be >= 0, got {self.route_phase}")
        ladder = (self.clearance_m, *self.narrow_clearances_m)
        if not all(np.isfinite(c) and c > 0 for c in ladder) or list(ladder) != sorted(ladder, reverse=True):
            raise ValueError(
                "ScanGuideConfig.narrow_clearances_m must be positive metres below clearance_m, in "
                f"decreasing order, got {self.narrow_clearances_m}"
            )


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


@dataclass(frozen=True, eq=False)
class _Tables:
    """What every search over one grid shares (_tables caches it)."""

    n: int
    resolution: float
    centres: np.ndarray  # (C, 3), _grid's
    norms: np.ndarray  # (C,) np.linalg.norm(centres, axis=1)
    surface: np.ndarray  # (C,) bool, _grid's
    steps: np.ndarray  # (13, 3) int64: each neighbour direction once (the edges' dst - src in _grid)
    step_lengths: np.ndarray  # (13,) the edges' lengths, bit for bit _grid's


@lru_cache(maxsize=4)
def _tables(cells_per_side: int, resolution: float) -> _Tables:
    centres, _, _, _, surface = _grid(cells_per_side, resolution)
    steps = [off for off in itertools.product((-1, 0, 1), repeat=3) if off > (0, 0, 0)]
    return _Tables(
        n=cells_per_side,
        resolution=resolution,
        centres=centres,
        norms=np.linalg.norm(centres, axis=1),
        surface=surface,
        steps=np.array(steps, np.int64),
        step_lengths=np.array([resolution * float(np.linalg.norm(off)) for off in steps]),  # as _grid
    )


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
        blocks = self.blocks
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
        calls, self._calls = self._calls, self._calls + 1
        # config.route_every: between searches the last target stands (kept as an offset from the
        # goal, so it is the same world point); a route just blocked is searched again at once.
        skip = (calls + c.route_phase) % c.route_every != 0 and self.blocks == blocks
        if skip and self._target_from_goal is not None:
            # The memory sees every tick, as with a search each tick; its points are only wanted
            # for a search.
            if c.memory_calls > 0:
                self._update_memory(_finite(points), goal)
            return self._target_from_goal + goal
        prefer = None if self._exit_from_goal is None else self._exit_from_goal + goal
        blocked = np.vstack([np.zeros((0, 3)), *self._blocked]) + goal
        points = self._remember(points, goal)
        target, exit_cell, self.route_clearance_m = _guide(
            points, goal, self.sensing_range, c, prefer, blocked
        )
        self._exit_from_goal = None if exit_cell is None else exit_cell - goal
        self._target_from_goal = target - goal
        return target

    def aim(self, points: np.ndarray, goal_rel: np.ndarray) -> np.ndarray:
        """The guide's direction at the full reach: this tick's target (__call__) stretched to
        min(R, |goal|). The target is the farthest point in sight along the path, often only a metre
        or two away (median 1.22 m on round-0 states), and a plan ramped to it crawls; aimed this
        way the straight line in the corridor went from 7/20 to 12/20 missions on forest-d10-n8's
        test seeds. What every consumer of the guide uses:
        `direct`, the network's goal feature and the expert that labels for it."""
        goal = np.asarray(goal_rel, float).reshape(3)
        target = self(points, goal)
        length = float(np.linalg.norm(target))
        if length <= 1e-9:
            return target
        return target * (min(self.sensing_range, float(np.linalg.norm(goal))) / length)

    def steady(self, points: np.ndarray, goal_rel: np.ndarray, ticks: int) -> np.ndarray:
        """(m,) bool: which of this tick's returns (ego frame, as given to the last call) lie in a
        memory voxel hit in each of the last `ticks` ticks, this one included: a surface that stayed
        put (a pillar, a wall, a parked drone), not one moving through (a flying drone, a moving
        obstacle crosses a 0.2 m voxel within a few ticks). All False without a memory."""
        pts = np.asarray(points, float).reshape(-1, 3)
        out = np.zeros(len(pts), bool)
        if self.config.memory_calls <= 0 or not len(self._sorted) or not len(pts):
            return out
        finite = np.isfinite(pts).all(axis=1)
        goal = np.asarray(goal_rel, float).reshape(3)
        codes = _pack(np.floor((pts[finite] - goal) / self.config.memory_voxel_m).astype(np.int64))
        at = np.minimum(np.searchsorted(self._sorted, codes), len(self._sorted) - 1)
        found = self._sorted[at] == codes
        slot = self._slot[at]
        out[np.flatnonzero(finite)] = found & (self._last[slot] == self._tick) & (self._streak[slot] >= ticks)
        return out

    def _remember(self, points: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """This tick's returns plus the remembered voxels' centres within the grid's reach (ego
        frame). Voxels are keyed in the goal's frame (world axes, origin at the goal), which stays
        fixed while the drone moves.

        The memory is a table of voxels in the order they were first hit (since they were last
        forgotten), which is the order the remembered points come out in (the kd-tree the guide
        builds on them depends on it), plus the same keys sorted, to look this tick's up."""
        c = self.config
        pts = _finite(points)
        if c.memory_calls <= 0:
            return pts
        self._update_memory(pts, goal)
        # Hit this tick (last == now): in this tick's returns already.
        kept = (self._hits >= c.memory_hits) & (self._last != self._tick)
        if not kept.any():
            return pts
        if c.memory_exact:
            remembered = self._points[kept] + goal
        else:
            remembered = (_unpack(self._codes[kept]).astype(float) + 0.5) * c.memory_voxel_m + goal
        reach = self.sensing_range + 2 * c.resolution_m + c.clearance_m
        remembered = remembered[np.all(np.abs(remembered) <= reach, axis=1)]
        return np.vstack([pts, remembered])

    def _update_memory(self, pts: np.ndarray, goal: np.ndarray) -> None:
        """Count this tick's returns (finite, ego frame) into the voxel memory and forget the voxels
        not hit for memory_calls ticks (_remember says how the memory is kept)."""
        c = self.config
        if c.memory_calls <= 0:
            return
        self._tick += 1
        rel = pts - goal  # the goal's frame
        all_codes = _pack(np.floor(rel / c.memory_voxel_m).astype(np.int64))
        if c.memory_exact:
            # One return per voxel (the first of the sorted keys).
            order = np.argsort(all_codes, kind="stable")
            sorted_codes = all_codes[order]
            first = np.ones(len(sorted_codes), bool)
            first[1:] = sorted_codes[1:] != sorted_codes[:-1]
            codes, where = sorted_codes[first], rel[order[first]]
        else:
            codes, where = _sorted_unique(all_codes), None
        at = np.searchsorted(self._sorted, codes)
        seen = at < len(self._sorted)
        seen[seen] = self._sorted[at[seen]] == codes[seen]
        slot = self._slot[at[seen]]
        self._hits[slot] += 1
        self._streak[slot] = np.where(self._last[slot] == self._tick - 1, self._streak[slot] + 1, 1)
        self._last[slot] = self._tick
        if where is not None:
            self._points[slot] = where[seen]
            self._points = np.concatenate([self._points, where[~seen]])
        fresh = codes[~seen]  # sorted, as the dict of old took them in
        count = len(self._codes)
        self._codes = np.concatenate([self._codes, fresh])
        self._hits = np.concatenate([self._hits, np.ones(len(fresh), np.int64)])
        self._last = np.concatenate([self._last, np.full(len(fresh), self._tick, np.int64)])
        self._streak = np.concatenate([self._streak, np.ones(len(fresh), np.int64)])
        if len(fresh):
            # What np.insert(sorted, at[~seen], fresh) gives, for both arrays from one placement:
            # the fresh keys land before the old ones at their insertion points, in order.
            placed = at[~seen] + np.arange(len(fresh))
            old_places = np.ones(len(self._sorted) + len(fresh), bool)
            old_places[placed] = False
            merged_sorted = np.empty(len(old_places), np.int64)
            merged_slot = np.empty(len(old_places), np.int64)
            merged_sorted[old_places], merged_sorted[placed] = self._sorted, fresh
            merged_slot[old_places], merged_slot[placed] = self._slot, np.arange(count, count + len(fresh))
            self._sorted, self._slot = merged_sorted, merged_slot
        alive = self._last > self._tick - c.memory_calls
        if not alive.all():
            renumber = np.cumsum(alive) - 1
            stays = alive[self._slot]
            self._sorted, self._slot = self._sorted[stays], renumber[self._slot[stays]]
            self._codes, self._hits, self._last = self._codes[alive], self._hits[alive], self._last[alive]
            if c.memory_exact:
                self._points = self._points[alive]
            self._streak = self._streak[alive]

    def reset(self) -> None:
        """Forget everything (a new flight)."""
        # The voxel memory (_remember): per voxel in first-hit order its key (_pack), the ticks it
        # was hit in and the last one; and the keys sorted with each one's place in that order.
        self._codes = np.zeros(0, np.int64)
        self._points = np.zeros((0, 3))  # config.memory_exact: each voxel's last return, minus the goal
        self._hits = np.zeros(0, np.int64)
        self._last = np.zeros(0, np.int64)
        self._streak = np.zeros(0, np.int64)  # consecutive ticks, up to the last, each voxel was hit in
        self._sorted = np.zeros(0, np.int64)
        self._slot = np.zeros(0, np.int64)
        self._tick = 0
        self._exit_from_goal: np.ndarray | None = None
        self._target_from_goal: np.ndarray | None = None
        self._blocked: list[np.ndarray] = []  # per blocked route, (k, 3) points minus the goal
        self._best, self._since = np.inf, 0
        self._calls = 0  # calls since the reset (config.route_every)
        self.blocks = 0  # routes blocked so far (a diagnostic)
        # The clearance of the route last searched (config.narrow_clearances_m); kept between searches.
        self.route_clearance_m = self.config.clearance_m


# A voxel key (3 int64) packed into one int64, 21 bits an axis, so that keys sort as the rows of
# np.unique(keys, axis=0) do (lexicographically): +-2^20 voxels, 200 km at 0.2 m.
_KEY_BITS = 21
_KEY_HALF = 1 << (_KEY_BITS - 1)


def _pack(keys: np.ndarray) -> np.ndarray:
    if keys.size and (keys.min() < -_KEY_HALF or keys.max() >= _KEY_HALF):
        raise ValueError(f"ScanGuide memory: a return {_KEY_HALF} voxels or more from the goal")
    k = keys + _KEY_HALF
    return (k[:, 0] << (2 * _KEY_BITS)) | (k[:, 1] << _KEY_BITS) | k[:, 2]


def _finite(points: np.ndarray) -> np.ndarray:
    """(m, 3) float the finite rows of `points`."""
    pts = np.asarray(points, float).reshape(-1, 3)
    return pts[np.isfinite(pts).all(axis=1)]


def _sorted_unique(codes: np.ndarray) -> np.ndarray:
    """np.unique of a 1-D array by a sort (a few hundred keys a tick: numpy's hash-based unique
    costs several times more at this size)."""
    codes = np.sort(codes)
    if len(codes) < 2:
        return codes
    keep = np.empty(len(codes), bool)
    keep[0] = True
    np.not_equal(codes[1:], codes[:-1], out=keep[1:])
    return codes[keep]


def _unpack(codes: np.ndarray) -> np.ndarray:
    mask = (1 << _KEY_BITS) - 1
    return np.stack([codes >> (2 * _KEY_BITS), (codes >> _KEY_BITS) & mask, codes & mask], axis=1) - _KEY_HALF


def guide_for(
    goal_source: str,
    sensing_range: float,
    clearance_m: float | None = None,
    route_every: int = 1,
    route_phase: int = 0,
    narrow_clearances_m: tuple[float, ...] = (),
) -> ScanGuide | None:
    """The guide a goal source names (None for "straight"); clearance_m: the path's standoff
    (default ScanGuideConfig's); route_every, route_phase: how often it searches its route;
    narrow_clearances_m: the narrower standoffs it may fall back on (ScanGuideConfig's), and with
    them a memory of exact returns (ScanGuideConfig.memory_exact: narrow routes need them). ValueError
    for an unknown source or a bad rate, "straight" included."""
    if goal_source not in GOAL_SOURCES:
        raise ValueError(f"goal_source must be one of {', '.join(GOAL_SOURCES)}, got {goal_source!r}")
    # Built first so a bad rate is refused whatever the source.
    config = ScanGuideConfig(
        memory_calls=MEMORY_CALLS if goal_source == "scan_memory" else 0,
        route_every=route_every,
        route_phase=route_phase,
    )
    if goal_source == "straight":
        return None
    if clearance_m is not None:
        config = dataclasses.replace(config, clearance_m=clearance_m)
    if narrow_clearances_m:
        config = dataclasses.replace(
            config, narrow_clearances_m=tuple(map(float, narrow_clearances_m)), memory_exact=True
        )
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
) -> tuple[np.ndarray, np.ndarray | None, float]:
    """(local goal, the chosen route's exit cell or None when the straight line is clear, the
    clearance the route keeps). prefer: the last exit (ego frame) for the hysteresis; blocked (B, 3):
    ego points whose surroundings the path must avoid, except near the drone and the goal. Tries
    config.clearance_m, then each of config.narrow_clearances_m, and takes a narrower route where no
    wider one exists or it is config.narrow_saving_m shorter."""
    goal = np.asarray(goal_rel, float).reshape(3)
    pts = _finite(points)
    dist_goal = float(np.linalg.norm(goal))
    straight = goal * min(1.0, sensing_range / max(dist_goal, 1e-12))
    if len(pts) == 0:
        return straight, None, config.clearance_m
    tree = cKDTree(pts)
    d0 = float(tree.query(np.zeros(3))[0])
    best: tuple[np.ndarray, np.ndarray | None, float] | None = None
    best_cost = np.inf
    for clearance in (config.clearance_m, *config.narrow_clearances_m):
        if best is not None and best_cost - config.narrow_saving_m <= dist_goal:
            break  # no route is shorter than the straight line: none narrower can win by the saving
        at = (
            config
            if clearance == config.clearance_m
            else dataclasses.replace(config, clearance_m=clearance, resolution_m=config.narrow_resolution_m)
        )
        found = _route(pts, tree, d0, goal, straight, sensing_range, at, prefer, blocked)
        if found is None:
            continue
        target, exit_cell, cost = found
        # A narrower route only where it is the only one or saves narrow_saving_m of path: where the
        # standard route goes round the passage (or out through the unseen parts of its walls).
        if best is None or cost < best_cost - config.narrow_saving_m:
            best, best_cost = (target, exit_cell, clearance), cost
    # Boxed in at every clearance: nothing better to say than the goal's direction.
    return best if best is not None else (straight, None, config.clearance_m)


def _route(
    pts: np.ndarray,
    tree: cKDTree,
    d0: float,
    goal: np.ndarray,
    straight: np.ndarray,
    sensing_range: float,
    config: ScanGuideConfig,
    prefer: np.ndarray | None,
    blocked: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None, float] | None:
    """_guide at one clearance (config.clearance_m): (local goal, exit cell, the route's cost to the
    goal in metres, hysteresis included), or None when no route leaves the grid. d0: the drone's
    distance to its nearest return."""
    # A drone already closer than the clearance (the planner's reliefs allow it) only needs a path
    # that gets no closer than it is.
    keep = min(config.clearance_m, d0) - 1e-3
    # What a straight line to a target must keep beyond its first half metre: the grid's own
    # standoff. At the bare clearance the corridor lets the drone creep along a trunk at best (at
    # share 0.5 a return 0.6 m away leaves it no room at all), and it parks there.
    view = config.clearance_m + 0.5 * config.resolution_m

    def in_sight(targets: np.ndarray) -> np.ndarray:
        return _in_sight(tree, targets, keep, view)

    if in_sight(straight[None])[0]:
        return straight, None, float(np.linalg.norm(goal))

    res = config.resolution_m
    n = 2 * int(np.ceil(sensing_range / res)) + 3  # R + one cell each way, odd: the drone is a centre
    grid = _tables(n, res)
    centres, surface = grid.centres, grid.surface
    free = ~_cells_near(pts, config.clearance_m + 0.5 * res, grid, lambda: tree)
    if blocked is not None and len(blocked):
        blocked = np.asarray(blocked, float).reshape(-1, 3)
        near = _cells_near(blocked, config.block_radius_m, grid, lambda: cKDTree(blocked))
        spared = (grid.norms <= 0.75) | (np.linalg.norm(centres - goal, axis=1) <= 1.0)
        free &= ~near | spared
    start = len(centres) // 2
    free[start] = False  # the drone joins the grid only through the cells below
    # The drone's first step: to each free cell within 1 m it sees with the clearance (so never
    # through the thin wall of returns a drone closer than the clearance may face).
    first = np.flatnonzero(free & (grid.norms <= 1.0))
    first = first[_segments_clear(tree, np.zeros(3), centres[first], keep)]
    cost, pred = _shortest_paths(grid, free, start, first, np.linalg.norm(centres[first], axis=1))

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
        return None
    if prefer is not None:
        to_goal = to_goal + config.keep_route * np.linalg.norm(centres[exits] - prefer, axis=1)
    best = int(np.argmin(to_goal))
    cost_to_goal = float(to_goal[best])
    cell = int(exits[best])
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
    return (targets[int(np.flatnonzero(seen)[-1])] if seen.any() else targets[0]), exit_cell, cost_to_goal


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


def _in_sight(
    tree: cKDTree, targets: np.ndarray, keep: float, view: float, skip_m: float = 0.5
) -> np.ndarray:
    """(K,) what `_segments_clear(tree, 0, targets, keep) & _segments_clear(tree, 0, targets, view,
    skip_m)` says, from one query of the samples instead of two (keep < view). The query at `view`
    gives each sample's nearest distance d when below view: d >= view is what the second call finds
    (its samples within skip_m of the drone aside: it moves them to 1e6, where no point is), d < keep
    what the first finds, but for a d within a rounding error of keep (cKDTree compares squares),
    which the first call's own query decides."""
    a = np.zeros(3)
    if (
        len(targets) == 0
        or not (0 < keep < view)
        or np.any(np.abs(tree.maxes) > 1e5)
        or np.any(np.abs(tree.mins) > 1e5)
    ):
        return _segments_clear(tree, a, targets, keep) & _segments_clear(
            tree, a, targets, view, skip_m=skip_m
        )
    # The samples, exactly as _segments_clear makes them.
    length = float(np.linalg.norm(targets - a, axis=1).max())
    steps = max(2, int(np.ceil(length / 0.1)) + 1)
    u = np.linspace(0.0, 1.0, steps)[1:]
    samples = a + u[None, :, None] * (targets - a)[:, None, :]
    skipped = np.linalg.norm(samples - a, axis=-1) <= skip_m
    d = tree.query(samples.reshape(-1, 3), distance_upper_bound=view)[0].reshape(len(targets), -1)
    seen = ~(np.isfinite(d) & ~skipped).any(axis=1)
    bound = keep * keep
    tol = 1e-9 * max(1.0, bound)
    d2 = d * d
    too_close = d2 < bound - tol
    tie = np.abs(d2 - bound) <= tol
    if tie.any():
        too_close[tie] = np.isfinite(tree.query(samples[tie], distance_upper_bound=keep)[0])
    return seen & ~too_close.any(axis=1)


# _cells_near's box distances are computed _STENCIL_CHUNK at a time (about 0.5 MB, cache-sized); past
# _STENCIL_MAX of them in all (8000 points at 0.85 m and 0.5 m cells) the tree's query is as fast.
_STENCIL_CHUNK = 1 << 16
_STENCIL_MAX = 1 << 19


def _cells_near(points: np.ndarray, radius: float, grid: _Tables, tree: Callable[[], cKDTree]) -> np.ndarray:
    """(C,) bool: which cells have one of `points` strictly nearer than `radius`: exactly what
    `np.isfinite(tree().query(grid.centres, distance_upper_bound=radius)[0])` says, at a fraction of
    its cost. The squared distances from each point to the k^3 cells of the box around it that holds
    every cell within the radius are computed here at once; a cell within a rounding error of the
    bound (cKDTree's arithmetic may differ from this one in the last bits) is left to the tree."""
    n, res, half = grid.n, grid.resolution, grid.n // 2
    reach = radius + 1e-6  # a hair more, so that rounding cannot leave a cell out of the box
    k = int(2 * reach // res) + 1  # the box's cells per axis
    # A point farther than `reach` beyond the grid's outer centres along an axis is near no cell.
    points = points[np.all(np.abs(points) <= half * res + reach, axis=1)]
    if len(points) * k**3 > _STENCIL_MAX:
        return np.isfinite(tree().query(grid.centres, distance_upper_bound=radius)[0])
    bound = radius * radius
    tol = 1e-9 * max(1.0, bound)  # orders of magnitude above the rounding error of either
    # Cell indices on a grid padded by k each side, where every box fits; cropped below.
    w = n + 2 * k
    box = ((np.arange(k)[:, None, None] * w + np.arange(k)[None, :, None]) * w + np.arange(k)).reshape(-1)
    padded = np.zeros(w**3, bool)
    ties = []
    step = max(1, _STENCIL_CHUNK // k**3)
    for at in range(0, len(points), step):
        p = np.ascontiguousarray(points[at : at + step].T)  # (3, m): the long axis last (numpy's inner loops)
        m = p.shape[1]
        lo = np.ceil((p - reach) / res)  # (3, m) the box's first cell, in cells from the centre
        # The centres' coordinates exactly as _grid computes them: (integer index - half) * res.
        d = (lo[:, None, :] + np.arange(k, dtype=float)[:, None]) * res - p[:, None, :]  # (3, k, m)
        d2 = d * d
        total = ((d2[0][:, None, None, :] + d2[1][None, :, None, :]) + d2[2][None, None, :, :]).reshape(-1, m)
        first = lo.astype(np.int64) + half + k
        base = (first[0] * w + first[1]) * w + first[2]
        hit = np.flatnonzero(total <= bound + tol)  # (box cell, point) pairs, flat
        sure = total.reshape(-1).take(hit) < bound - tol
        if not sure.all():  # a distance within tol of the bound
            ties.append(box[hit[~sure] // m] + base[hit[~sure] % m])
            hit = hit[sure]
        which = hit // m
        padded[box[which] + base[hit - which * m]] = True
    near = padded.reshape(w, w, w)[k : k + n, k : k + n, k : k + n].reshape(-1)
    if ties:
        ijk = np.stack(np.unravel_index(np.concatenate(ties), (w, w, w))) - k
        ijk = ijk[:, np.all((ijk >= 0) & (ijk < n), axis=0)]  # padding cells are no cells
        cell = np.unique((ijk[0] * n + ijk[1]) * n + ijk[2])
        cell = cell[~near[cell]]
        if cell.size:
            near[cell] = np.isfinite(tree().query(grid.centres[cell], distance_upper_bound=radius)[0])
    return near


def _shortest_paths(
    grid: _Tables, free: np.ndarray, start: int, first: np.ndarray, first_length: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """scipy's dijkstra (cost, predecessor) from `start` over the undirected graph of _grid's edges
    between free cells plus the edges (start, first) of length `first_length`, ties included
    (agent/guide_kernels.py, compiled). `free[start]` must be False (the start's edges are `first`)."""
    return guide_kernels.shortest_paths(
        np.ascontiguousarray(free, bool),
        grid.n,
        grid.steps,
        grid.step_lengths,
        int(start),
        np.ascontiguousarray(first, np.int64),
        np.ascontiguousarray(first_length, float),
    )
