"""World generators: `forest`, `corridor` and `none` (registry `GENERATORS`, `get_generator`), the agent
placements they use, the fill of a region to a target obstacle density, and `Region`, `occupied` and
`measure_density` (the density's definition is in world/README.md). Each turns a typed config, the agents'
spec, a count and an rng into a `GeneratedWorld`; world/scenarios.py's `expand` calls them. Which
generators a scenario file may name, with their configs and placements, is the file format's business
(`GENERATOR_FORMATS`, comms/scenario_schema.py): there is one generator here for each.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from comms import obstacle_geometry
from comms.scenario_schema import (
    GENERATOR_FORMATS,
    AgentsSpec,
    CorridorConfig,
    ForestConfig,
    GeneratorConfig,
    Motion,
    NoneConfig,
    Obstacle,
    ScenarioError,
    Vec3,
    _vec,
)

# The passage keeper's voxel (m): the closed corridor's guaranteed passage is known to half of it.
PASSAGE_VOXEL_M = 0.2

# ---------------------------------------------------------------------------------------------
# Regions (for placement and density)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """The volume a generator fills: a sphere (`radius`) or an axis-aligned box (`half_size`)."""

    kind: str
    center: Vec3
    radius: float | None = None
    half_size: Vec3 | None = None

    @property
    def volume(self) -> float:
        if self.kind == "sphere":
            return 4.0 / 3.0 * math.pi * float(self.radius) ** 3
        return float(np.prod(2.0 * np.asarray(self.half_size)))

    def distance_outside(self, points: np.ndarray) -> np.ndarray:
        """(n,) how far each point lies outside the region, metres (0 inside)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(self.center, dtype=float)
        if self.kind == "sphere":
            return np.maximum(np.linalg.norm(p, axis=1) - float(self.radius), 0.0)
        beyond = np.maximum(np.abs(p) - np.asarray(self.half_size, dtype=float), 0.0)
        return np.linalg.norm(beyond, axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points uniformly distributed in the region: (n, 3)."""
        c = np.asarray(self.center, dtype=float)
        if self.kind == "sphere":
            d = rng.normal(size=(n, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            r = float(self.radius) * rng.random(n) ** (1.0 / 3.0)
            return c + d * r[:, None]
        h = np.asarray(self.half_size, dtype=float)
        return c + rng.uniform(-h, h, size=(n, 3))


def occupied(points: np.ndarray, obstacles: Sequence[Obstacle], t: float = 0.0) -> np.ndarray:
    """Boolean mask (n,): which points lie inside at least one obstacle at time t."""
    points = np.asarray(points, dtype=float)
    order = np.argsort(points[:, 0], kind="stable")
    sorted_points = points[order]
    inside = np.zeros(len(points), dtype=bool)
    for ob in obstacles:
        inside[order[_inside_sorted(sorted_points, ob, t)]] = True
    return inside


def _inside_sorted(points: np.ndarray, ob: Obstacle, t: float) -> np.ndarray:
    """Indices of the points (sorted by x) inside the obstacle. Culled to the x-slab of its bounding
    box by bisection, then to the box: a forest has ~200 obstacles and 1e5 samples."""
    pos = ob.position(t)
    half = ob.half_extents() + 1e-9
    lo, hi = np.searchsorted(points[:, 0], [pos[0] - half[0], pos[0] + half[0]])
    slab = points[lo:hi]
    near = np.flatnonzero(np.all(np.abs(slab - pos) <= half, axis=1))
    if not near.size:
        return near
    return lo + near[ob.sdf(slab[near], t) <= 0.0]


def measure_density(
    obstacles: Sequence[Obstacle], region: Region, n_samples: int = 200_000, seed: int = 0, t: float = 0.0
) -> float:
    """Obstacle density as defined in world/README.md: the fraction of the region's volume inside at
    least one obstacle at time t, by Monte Carlo with n_samples uniform points (std error
    sqrt(p (1-p) / n), 0.07 points at p = 0.1 and n = 2e5)."""
    pts = region.sample(n_samples, np.random.default_rng(seed))
    return float(occupied(pts, obstacles, t).mean())


# ---------------------------------------------------------------------------------------------
# Generators: generator + agents + count + rng -> obstacles, starts and goals
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GeneratedWorld:
    obstacles: tuple[Obstacle, ...]
    starts: np.ndarray
    goals: np.ndarray
    region: Region | None
    density: float | None


@dataclass(frozen=True)
class Generator:
    """A named world generator: its typed config, the placements it supports and its build function
    `build(config, agents, n_agents, rng) -> GeneratedWorld`."""

    name: str
    config_type: type
    placements: tuple[str, ...]
    build: Callable[[Any, AgentsSpec, int, np.random.Generator, str], GeneratedWorld]

    def default_config(self) -> GeneratorConfig:
        return self.config_type()


# --- placement ---------------------------------------------------------------------------------


def _explicit(agents: AgentsSpec) -> tuple[np.ndarray, np.ndarray]:
    starts = np.array([e.start for e in agents.explicit], dtype=float).reshape(-1, 3)
    goals = np.array([e.goal for e in agents.explicit], dtype=float).reshape(-1, 3)
    return starts, goals


def _well_separated(candidate: np.ndarray, taken: list[np.ndarray], min_sep: float) -> bool:
    return all(np.linalg.norm(candidate - p) >= min_sep for p in taken)


def _antipodal_sphere(
    n: int, radius: float, agents: AgentsSpec, rng: np.random.Generator, max_elev_deg: float, src: str
) -> tuple[np.ndarray, np.ndarray]:
    """Random points on the sphere (elevation within +-max_elev_deg), goals at their antipodes; every
    start and goal at least min_separation from every other one."""
    sin_max = math.sin(math.radians(max_elev_deg))
    taken: list[np.ndarray] = []
    starts = []
    for _ in range(20_000):
        if len(starts) == n:
            break
        z = rng.uniform(-sin_max, sin_max)  # uniform z <=> uniform on the sphere's band
        phi = rng.uniform(0.0, 2 * math.pi)
        rho = math.sqrt(max(0.0, 1.0 - z * z))
        p = radius * np.array([rho * math.cos(phi), rho * math.sin(phi), z])
        if _well_separated(p, taken, agents.min_separation) and _well_separated(
            -p, taken, agents.min_separation
        ):
            starts.append(p)
            taken += [p, -p]
    if len(starts) < n:
        raise ScenarioError(
            src, "agents.min_separation", f"could not place {n} agents {agents.min_separation} m apart"
        )
    s = np.array(starts)
    return s, -s


def _corridor_ends(
    n: int, cfg: CorridorConfig, agents: AgentsSpec, rng: np.random.Generator, src: str
) -> tuple[np.ndarray, np.ndarray]:
    """Starts on one end face (x = -length/2), goals on the other; with `bidirectional`, odd drones
    fly the other way. Cross-section positions uniform, `margin` or more from the walls."""
    half_w = cfg.width / 2 - cfg.margin
    lo_z, hi_z = cfg.margin, cfg.height - cfg.margin
    if half_w <= 0 or hi_z <= lo_z:
        raise ScenarioError(src, "world.margin", "expected a margin smaller than half the cross-section")
    if cfg.walls and cfg.end_space < cfg.margin:
        raise ScenarioError(
            src, "world.end_space", f"expected at least the margin ({cfg.margin} m), got {cfg.end_space}"
        )

    def draw(x: float, taken: list[np.ndarray]) -> np.ndarray | None:
        for _ in range(2_000):
            p = np.array([x, rng.uniform(-half_w, half_w), rng.uniform(lo_z, hi_z)])
            if _well_separated(p, taken, agents.min_separation):
                taken.append(p)
                return p
        return None

    # Random sequential placement can paint itself into a corner on a crowded face: start the face
    # over rather than give up.
    for _ in range(50):
        taken: list[np.ndarray] = []
        starts, goals = [], []
        for i in range(n):
            sign = -1.0 if (cfg.bidirectional and i % 2 == 1) else 1.0
            start, goal = draw(-sign * cfg.length / 2, taken), draw(sign * cfg.length / 2, taken)
            if start is None or goal is None:
                break
            starts.append(start)
            goals.append(goal)
        else:
            return np.array(starts), np.array(goals)
    raise ScenarioError(
        src, "agents.min_separation", f"could not place {n} agents {agents.min_separation} m apart"
    )


def _place(
    agents: AgentsSpec,
    n: int,
    rng: np.random.Generator,
    src: str,
    sphere: tuple[float, float] | None = None,
    corridor: CorridorConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    if agents.placement == "explicit":
        return _explicit(agents)
    if agents.placement == "antipodal_sphere" and sphere is not None:
        return _antipodal_sphere(n, sphere[0], agents, rng, sphere[1], src)
    if agents.placement == "corridor_ends" and corridor is not None:
        return _corridor_ends(n, corridor, agents, rng, src)
    raise ScenarioError(src, "agents.placement", f"placement {agents.placement!r} not supported here")


# --- filling a region to a density ---------------------------------------------------------------


def _is_clear(ob: Obstacle, keep: np.ndarray, clearance: float) -> bool:
    """Is every keep point (start/goal) at least `clearance` from the obstacle at all times?"""
    if not len(keep):
        return True
    if ob.motion is None:
        return bool(ob.sdf(keep).min() >= clearance)
    # Whole trefoil: the obstacle stays within reach + bounding radius of its centre.
    d = np.linalg.norm(keep - np.asarray(ob.center), axis=1) - ob.motion.reach() - ob.bounding_radius()
    return bool(d.min() >= clearance)


def _fill(
    region: Region,
    density: float,
    dynamic_fraction: float,
    make_static: Callable[[], Obstacle | None],
    make_dynamic: Callable[[], Obstacle | None],
    keep: np.ndarray,
    clearance: float,
    n_samples: int,
    rng: np.random.Generator,
    src: str,
    admit: Callable[[Obstacle], bool] | None = None,
) -> tuple[tuple[Obstacle, ...], float]:
    """Add obstacles (dynamic ones so that their share of the count tracks dynamic_fraction) until the
    Monte Carlo occupied fraction of the region at t = 0 reaches `density`; keep the last one only if
    that lands closer to the target. `admit`: a last say on each candidate (the corridor's passage
    keeper), asked only of those that would be kept. Returns the obstacles and the measured density."""
    samples = region.sample(n_samples, rng)
    samples = samples[np.argsort(samples[:, 0], kind="stable")]
    inside = np.zeros(n_samples, dtype=bool)
    count = 0
    obstacles: list[Obstacle] = []
    n_dynamic = 0
    fraction = 0.0
    failures = 0

    def refuse() -> None:
        nonlocal failures
        failures += 1
        if failures > 50_000:
            raise ScenarioError(
                src, "world.density", f"could not reach density {density} (got {fraction:.3f})"
            )

    while fraction < density:
        dynamic = n_dynamic < dynamic_fraction * (len(obstacles) + 1) - 1e-9
        ob = make_dynamic() if dynamic else make_static()
        if ob is None or not _is_clear(ob, keep, clearance):
            refuse()
            continue
        hits = _inside_sorted(samples, ob, 0.0)
        fresh = hits[~inside[hits]]
        new_fraction = (count + len(fresh)) / n_samples
        if new_fraction >= density and abs(new_fraction - density) > abs(fraction - density) and obstacles:
            break
        if admit is not None and not admit(ob):
            refuse()
            continue
        inside[fresh] = True
        count += len(fresh)
        fraction = new_fraction
        obstacles.append(ob)
        n_dynamic += int(dynamic)
    return tuple(obstacles), fraction


def _trefoil_sphere(
    rng: np.random.Generator, center: np.ndarray, radius: float, cap: float, min_frac: float, width: float
) -> Obstacle:
    motion = Motion(
        kind="trefoil",
        speed=float(cap * rng.uniform(min_frac, 1.0)),
        width=float(width),
        phase=float(rng.uniform(0.0, 2 * math.pi)),
    )
    return Obstacle(shape="sphere", center=_vec(center), radius=float(radius), motion=motion)


def _build_forest(
    cfg: ForestConfig, agents: AgentsSpec, n: int, rng: np.random.Generator, src: str
) -> GeneratedWorld:
    rng_place, rng_obs, rng_mc = rng.spawn(3)
    starts, goals = _place(agents, n, rng_place, src, sphere=(cfg.radius, cfg.max_elevation_deg))
    region = Region("sphere", (0.0, 0.0, 0.0), radius=cfg.radius)
    R = cfg.radius

    def make_static() -> Obstacle | None:
        r = rng_obs.uniform(*cfg.static_radius)
        rho = R * math.sqrt(rng_obs.random())
        phi = rng_obs.uniform(0, 2 * math.pi)
        half = math.sqrt(max(0.0, R * R - rho * rho))  # trunk clipped to the sphere
        if half < 0.5:
            return None
        c = (rho * math.cos(phi), rho * math.sin(phi), 0.0)
        return Obstacle(
            shape="cylinder", center=c, radius=float(r), half_length=float(half), axis=(0.0, 0.0, 1.0)
        )

    def make_dynamic() -> Obstacle | None:
        r = rng_obs.uniform(*cfg.dynamic_radius)
        inner = R - obstacle_geometry.trefoil_reach(cfg.trefoil_width) - r
        if inner <= 0:
            return None
        d = rng_obs.normal(size=3)
        c = d / np.linalg.norm(d) * inner * rng_obs.random() ** (1 / 3)
        return _trefoil_sphere(rng_obs, c, r, cfg.obstacle_speed, cfg.min_speed_fraction, cfg.trefoil_width)

    keep = np.concatenate([starts, goals])
    obstacles, density = _fill(
        region,
        cfg.density,
        cfg.dynamic_fraction,
        make_static,
        make_dynamic,
        keep,
        cfg.clearance,
        cfg.density_samples,
        rng_mc,
        src,
    )
    return GeneratedWorld(obstacles, starts, goals, region, density)


def _build_corridor(
    cfg: CorridorConfig, agents: AgentsSpec, n: int, rng: np.random.Generator, src: str
) -> GeneratedWorld:
    rng_place, rng_obs, rng_mc = rng.spawn(3)
    starts, goals = _place(agents, n, rng_place, src, corridor=cfg)
    L, W, H = cfg.length, cfg.width, cfg.height
    region = Region("box", (0.0, 0.0, H / 2), half_size=(L / 2, W / 2, H / 2))

    def make_static() -> Obstacle | None:
        r = float(rng_obs.uniform(*cfg.static_radius))
        x = float(rng_obs.uniform(-L / 2 + r, L / 2 - r))
        if rng_obs.random() < cfg.horizontal_fraction:
            z = float(rng_obs.uniform(r, H - r))
            return Obstacle(
                shape="cylinder", center=(x, 0.0, z), radius=r, half_length=W / 2, axis=(0.0, 1.0, 0.0)
            )
        y = float(rng_obs.uniform(-W / 2 + r, W / 2 - r))
        return Obstacle(
            shape="cylinder", center=(x, y, H / 2), radius=r, half_length=H / 2, axis=(0.0, 0.0, 1.0)
        )

    def make_dynamic() -> Obstacle | None:
        r = float(rng_obs.uniform(*cfg.dynamic_radius))
        m = obstacle_geometry.trefoil_reach(cfg.trefoil_width) + r
        half = np.array([L / 2, W / 2, H / 2]) - m
        if np.any(half <= 0):
            return None
        c = np.array([0.0, 0.0, H / 2]) + rng_obs.uniform(-half, half)
        return _trefoil_sphere(rng_obs, c, r, cfg.obstacle_speed, cfg.min_speed_fraction, cfg.trefoil_width)

    keep = np.concatenate([starts, goals])
    passage = _PassageKeeper(cfg, src) if cfg.walls and cfg.passage_clearance > 0 else None
    obstacles, density = _fill(
        region,
        cfg.density,
        cfg.dynamic_fraction,
        make_static,
        make_dynamic,
        keep,
        cfg.clearance,
        cfg.density_samples,
        rng_mc,
        src,
        admit=None if passage is None else passage.admit,
    )
    if cfg.walls:
        obstacles += _corridor_walls(cfg)
    _check_clear_of_surfaces(obstacles, keep, min(cfg.margin, cfg.clearance), src)
    return GeneratedWorld(obstacles, starts, goals, region, density)


class _PassageKeeper:
    """Keeps the closed corridor passable: a static pillar is admitted only if, with it, the voxels
    (PASSAGE_VOXEL_M cells) whose centres lie `passage_clearance` or more from every wall and admitted
    pillar still join the space behind the start face to the space behind the goal face, face to face
    (6-connected). Consecutive centres of such a chain are one voxel apart, so the route along it keeps
    passage_clearance minus half a voxel from every static surface. Moving obstacles are not counted:
    they leave any passage free again."""

    def __init__(self, cfg: CorridorConfig, src: str) -> None:
        h, c = PASSAGE_VOXEL_M, cfg.passage_clearance
        half_x = cfg.length / 2 + cfg.end_space
        self.xs = np.arange(-half_x + h / 2, half_x, h)
        self.ys = np.arange(-cfg.width / 2 + h / 2, cfg.width / 2, h)
        self.zs = np.arange(h / 2, cfg.height, h)
        self.h, self.c = h, c
        x, y, z = np.meshgrid(self.xs, self.ys, self.zs, indexing="ij")
        to_wall = np.minimum.reduce([half_x - np.abs(x), cfg.width / 2 - np.abs(y), z, cfg.height - z])
        self.free = to_wall >= c
        self.start_slab = self.xs < -cfg.length / 2  # behind the start face (and the goal face below)
        self.goal_slab = self.xs > cfg.length / 2
        if not self.free[self.start_slab].any() or not self.free[self.goal_slab].any():
            raise ScenarioError(
                src,
                "world.passage_clearance",
                f"{cfg.passage_clearance} m from every wall leaves no room behind the start and goal faces",
            )

    def admit(self, ob: Obstacle) -> bool:
        if ob.is_dynamic:
            return True
        lo, hi = ob.position(0.0) - ob.half_extents() - self.c, ob.position(0.0) + ob.half_extents() + self.c
        ix = slice(*np.searchsorted(self.xs, [lo[0], hi[0]]))
        iy = slice(*np.searchsorted(self.ys, [lo[1], hi[1]]))
        iz = slice(*np.searchsorted(self.zs, [lo[2], hi[2]]))
        x, y, z = np.meshgrid(self.xs[ix], self.ys[iy], self.zs[iz], indexing="ij")
        near = (ob.sdf(np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)) < self.c).reshape(x.shape)
        trial = self.free.copy()
        trial[ix, iy, iz] &= ~near
        if not self._connected(trial):
            return False
        self.free = trial
        return True

    def _connected(self, free: np.ndarray) -> bool:
        labels, _ = ndimage.label(free)  # face neighbours only
        start = np.unique(labels[self.start_slab])
        goal = np.unique(labels[self.goal_slab])
        return bool(np.intersect1d(start[start > 0], goal[goal > 0]).size)


def _corridor_walls(cfg: CorridorConfig) -> tuple[Obstacle, ...]:
    """Six thin boxes just outside the corridor's region (so they never count towards its density):
    side walls, floor and ceiling along the whole flight space, and end walls `end_space` behind the
    start and goal faces. The passage is closed: a drone can only reach its goal through it."""
    L, W, H, t = cfg.length, cfg.width, cfg.height, 0.05
    half_x = L / 2 + cfg.end_space  # the flight space along x, end walls excluded
    return (
        Obstacle(shape="box", center=(0.0, -W / 2 - t, H / 2), half_size=(half_x + 2 * t, t, H / 2 + 2 * t)),
        Obstacle(shape="box", center=(0.0, W / 2 + t, H / 2), half_size=(half_x + 2 * t, t, H / 2 + 2 * t)),
        Obstacle(shape="box", center=(0.0, 0.0, -t), half_size=(half_x, W / 2, t)),
        Obstacle(shape="box", center=(0.0, 0.0, H + t), half_size=(half_x, W / 2, t)),
        Obstacle(shape="box", center=(-half_x - t, 0.0, H / 2), half_size=(t, W / 2, H / 2)),
        Obstacle(shape="box", center=(half_x + t, 0.0, H / 2), half_size=(t, W / 2, H / 2)),
    )


def _check_clear_of_surfaces(
    obstacles: Sequence[Obstacle], keep: np.ndarray, clearance: float, src: str
) -> None:
    """Every start and goal at least `clearance` from every surface (moving ones over their whole
    path), checked on the finished world: walls and pillars alike."""
    for k, ob in enumerate(obstacles):
        if not _is_clear(ob, keep, clearance - 1e-9):
            raise ScenarioError(
                src,
                "world.margin",
                f"a start or goal lies within {clearance} m of obstacle {k} ({ob.shape}); "
                "expected every start and goal clear of every surface",
            )


def _build_none(
    cfg: NoneConfig, agents: AgentsSpec, n: int, rng: np.random.Generator, src: str
) -> GeneratedWorld:
    starts, goals = _place(agents, n, rng, src, sphere=(cfg.radius, 90.0))
    return GeneratedWorld((), starts, goals, None, None)


_BUILDS = {"forest": _build_forest, "corridor": _build_corridor, "none": _build_none}
# One generator per name the file format knows, with the format's config type and placements.
GENERATORS: dict[str, Generator] = {
    name: Generator(name, fmt.config_type, fmt.placements, _BUILDS[name])
    for name, fmt in GENERATOR_FORMATS.items()
}


def get_generator(name: str) -> Generator:
    """The generator registered under `name`; the error lists the valid names."""
    try:
        return GENERATORS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown generator {name!r}; valid: {', '.join(sorted(GENERATORS))}") from None
