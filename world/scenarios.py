"""Scenario files: load and validate the YAML format of DESIGN.md ("Scenario files") into frozen
dataclasses, and expand a scenario (generator + seed + agent count) into the concrete obstacles and
agent starts/goals that `world.model` builds and `world.sim.World` flies. No MuJoCo here.

Errors are `ScenarioError`s naming the file, the field path (`obstacles[2].motion.speed`) and what was
expected; unknown keys are errors. Generators resolve by name through `GENERATORS` (`get_generator`).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from comms.faults import FAULT_FILE_KEYS, FaultFieldError, FaultPlan
from world import geometry

SCHEMA_VERSION = 1
Vec3 = tuple[float, float, float]
DYNAMICS = ("kinematic", "crazyflie")
SHAPES = ("sphere", "cylinder", "box")
PLACEMENTS = ("antipodal_sphere", "corridor_ends", "explicit")
MOTION_KINDS = ("trefoil",)


class ScenarioError(ValueError):
    """A scenario file (or dict) that does not validate, or a generator that cannot satisfy it."""

    def __init__(self, source: str, field_path: str, message: str) -> None:
        super().__init__(f"{source}: {field_path}: {message}")
        self.source = source
        self.field_path = field_path
        self.detail = message


# ---------------------------------------------------------------------------------------------
# Typed scenario
# ---------------------------------------------------------------------------------------------


def _bounded(default: Any = dataclasses.MISSING, **bounds: float) -> Any:
    """A dataclass field with numeric bounds (gt/ge/lt/le) the generic parser checks."""
    return field(default=default, metadata=bounds)


@dataclass(frozen=True)
class Limits:
    """Physical limits of every drone: per-axis speed and acceleration caps, body radius d, horizon t_f."""

    v_max: Vec3
    a_max: Vec3
    radius: float
    horizon: float


@dataclass(frozen=True)
class Sensing:
    """The 360-degree LiDAR and the scan/plan rate (the world's tick)."""

    range: float = 4.0
    rate_hz: float = 15.0
    max_points: int = 1500
    rays: int = 1504


@dataclass(frozen=True)
class Motion:
    """A dynamic obstacle's motion: a trefoil knot of largest extent `width` (m) around the obstacle's
    `center`, parameter advancing so that the largest speed along the loop is `speed` (m/s)."""

    kind: str
    speed: float
    width: float = 1.0
    phase: float = 0.0

    def offset(self, t: float | np.ndarray) -> np.ndarray:
        return geometry.trefoil_offset(self.width, self.speed, self.phase, t)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        return geometry.trefoil_velocity(self.width, self.speed, self.phase, t)

    def reach(self) -> float:
        return geometry.trefoil_reach(self.width)


@dataclass(frozen=True)
class Obstacle:
    """A sphere, a capped cylinder (flat ends, `axis` a unit vector) or an axis-aligned box. A moving
    obstacle's `center` is the centre of its trefoil; its pose at time t is `position(t)`."""

    shape: str
    center: Vec3
    radius: float | None = None
    half_length: float | None = None
    axis: Vec3 | None = None
    half_size: Vec3 | None = None
    motion: Motion | None = None

    @property
    def is_dynamic(self) -> bool:
        return self.motion is not None

    def position(self, t: float = 0.0) -> np.ndarray:
        c = np.asarray(self.center, dtype=float)
        return c if self.motion is None else c + self.motion.offset(float(t))

    def velocity(self, t: float = 0.0) -> np.ndarray:
        return np.zeros(3) if self.motion is None else self.motion.velocity(float(t))

    def sdf(self, points: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Signed distance (m) from points (n, 3) to this obstacle's surface at time t."""
        return geometry.shape_sdf(
            points,
            self.shape,
            self.position(t),
            radius=self.radius,
            half_length=self.half_length,
            axis=None if self.axis is None else np.asarray(self.axis),
            half_size=None if self.half_size is None else np.asarray(self.half_size),
        )

    def bounding_radius(self) -> float:
        return geometry.shape_bounding_radius(
            self.shape,
            radius=self.radius,
            half_length=self.half_length,
            half_size=None if self.half_size is None else np.asarray(self.half_size),
        )

    def half_extents(self) -> np.ndarray:
        """Half sizes of the shape's axis-aligned bounding box (about its current position)."""
        if self.shape == "sphere":
            return np.full(3, float(self.radius))
        if self.shape == "box":
            return np.asarray(self.half_size, dtype=float)
        a = np.abs(np.asarray(self.axis, dtype=float))
        return a * float(self.half_length) + float(self.radius) * np.sqrt(np.clip(1.0 - a**2, 0.0, 1.0))


@dataclass(frozen=True)
class AgentEndpoints:
    start: Vec3
    goal: Vec3


@dataclass(frozen=True)
class AgentsSpec:
    """How many drones, and where they start and go. `goal_tolerance` (m): an agent has reached its
    goal when its centre is within this distance of it. `min_separation` (m): least distance between
    any two generated start/goal points."""

    count: int
    placement: str
    explicit: tuple[AgentEndpoints, ...] = ()
    goal_tolerance: float = 0.3
    min_separation: float = 0.6


# Generator configs. Field metadata carries the bounds the parser checks; defaults are the paper's.


@dataclass(frozen=True)
class ForestConfig:
    """Forest in a sphere (paper, TRAINING): vertical trunks clipped to the sphere (static) and
    spheres on trefoil knots (dynamic). `density` as defined in world/README.md."""

    radius: float = _bounded(10.0, gt=0)
    density: float = _bounded(0.10, ge=0, le=0.4)
    dynamic_fraction: float = _bounded(0.5, ge=0, le=1)  # fraction of the obstacle *count*
    obstacle_speed: float = _bounded(2.0, gt=0)  # speed cap (m/s); each draws U[min_speed_fraction, 1] x cap
    min_speed_fraction: float = _bounded(0.5, ge=0, le=1)
    trefoil_width: float = _bounded(1.0, gt=0)
    static_radius: tuple[float, float] = _bounded((0.2, 0.5), gt=0)
    dynamic_radius: tuple[float, float] = _bounded((0.3, 0.6), gt=0)
    clearance: float = _bounded(1.0, ge=0)  # least surface distance from any start/goal, at all times
    max_elevation_deg: float = _bounded(90.0, ge=0, le=90)  # starts' elevation band on the sphere
    density_samples: int = _bounded(100_000, ge=1000)


@dataclass(frozen=True)
class CorridorConfig:
    """Corridor (paper, EXPERIMENTS): a `length` x `width` x `height` box along x, with vertical
    pillars (floor to ceiling), horizontal pillars (wall to wall, along y) and dynamic spheres."""

    length: float = _bounded(20.0, gt=0)
    width: float = _bounded(8.0, gt=0)
    height: float = _bounded(4.0, gt=0)
    density: float = _bounded(0.10, ge=0, le=0.4)
    dynamic_fraction: float = _bounded(0.5, ge=0, le=1)
    horizontal_fraction: float = _bounded(0.4, ge=0, le=1)  # of the static pillars
    obstacle_speed: float = _bounded(2.0, gt=0)
    min_speed_fraction: float = _bounded(0.5, ge=0, le=1)
    trefoil_width: float = _bounded(1.0, gt=0)
    static_radius: tuple[float, float] = _bounded((0.15, 0.35), gt=0)
    dynamic_radius: tuple[float, float] = _bounded((0.2, 0.4), gt=0)
    clearance: float = _bounded(1.0, ge=0)
    walls: bool = True  # side walls, floor and ceiling (thin boxes just outside the region)
    margin: float = _bounded(0.5, ge=0)  # starts/goals this far inside the corridor's cross-section
    bidirectional: bool = True  # odd-numbered drones fly the other way
    density_samples: int = _bounded(100_000, ge=1000)


@dataclass(frozen=True)
class NoneConfig:
    """No obstacles. `radius` is used only by the antipodal_sphere placement."""

    radius: float = _bounded(10.0, gt=0)


GeneratorConfig = ForestConfig | CorridorConfig | NoneConfig


@dataclass(frozen=True)
class WorldSpec:
    generator: str
    config: GeneratorConfig


@dataclass(frozen=True)
class Scenario:
    """One validated scenario file. `physics_dt` (s): the world's inner step (collision checks in
    kinematic mode, the integrator step in Crazyflie mode). `ground_z` (m, optional): a ground plane; a
    drone whose centre comes within its radius of it has hit the ground (None: no ground). `faults`
    (optional): the run's faults written down, in launch/swarm.py's flags' vocabulary (comms/faults.py
    FaultPlan); only the launcher acts on them, the world and agents ignore the block."""

    name: str
    seed: int
    dynamics: str
    limits: Limits
    sensing: Sensing
    timeout_s: float
    world: WorldSpec
    agents: AgentsSpec
    obstacles: tuple[Obstacle, ...] = ()
    physics_dt: float = 0.01
    ground_z: float | None = None
    faults: FaultPlan | None = None
    version: int = SCHEMA_VERSION
    source: str = field(default="<memory>", compare=False)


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
# Expansion: generator + seed + agent count -> concrete world
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ExpandedScenario:
    """A scenario made concrete: every obstacle (generated + explicit) and each agent's start and goal
    (read-only (n, 3) arrays). `density` is the generator's own Monte Carlo measure at t = 0 (None
    without a region)."""

    scenario: Scenario
    seed: int
    starts: np.ndarray
    goals: np.ndarray
    obstacles: tuple[Obstacle, ...]
    region: Region | None
    density: float | None

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def name(self) -> str:
        return self.scenario.name

    def to_scenario(self) -> Scenario:
        """The same world as a self-contained scenario (generator none, explicit obstacles and
        placement): what a generator 'writes in the same format'."""
        cfg = NoneConfig()
        endpoints = tuple(
            AgentEndpoints(_vec(s), _vec(g)) for s, g in zip(self.starts, self.goals, strict=True)
        )
        return dataclasses.replace(
            self.scenario,
            seed=self.seed,
            world=WorldSpec("none", cfg),
            agents=dataclasses.replace(
                self.scenario.agents, count=self.n_agents, placement="explicit", explicit=endpoints
            ),
            obstacles=self.obstacles,
        )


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


def expand(scenario: Scenario, n_agents: int | None = None, seed: int | None = None) -> ExpandedScenario:
    """Concrete obstacles and starts/goals for `scenario`, deterministic per (seed, n_agents); seed and
    n_agents default to the file's."""
    seed = scenario.seed if seed is None else int(seed)
    n = scenario.agents.count if n_agents is None else int(n_agents)
    src = scenario.source
    if n < 1:
        raise ScenarioError(src, "agents.count", f"expected at least 1 agent, got {n}")
    if scenario.agents.placement == "explicit" and n != len(scenario.agents.explicit):
        raise ScenarioError(
            src, "agents.count", f"explicit placement lists {len(scenario.agents.explicit)} agents, asked {n}"
        )
    gen = get_generator(scenario.world.generator)
    rng = np.random.default_rng(np.random.SeedSequence([seed, n]))
    built = gen.build(scenario.world.config, scenario.agents, n, rng, src)
    starts = np.array(built.starts, dtype=float)
    goals = np.array(built.goals, dtype=float)
    starts.setflags(write=False)
    goals.setflags(write=False)
    _check_start_spacing(starts, scenario.limits.radius, src)
    return ExpandedScenario(
        scenario=scenario,
        seed=seed,
        starts=starts,
        goals=goals,
        obstacles=built.obstacles + scenario.obstacles,
        region=built.region,
        density=built.density,
    )


def _check_start_spacing(starts: np.ndarray, radius: float, src: str) -> None:
    # Two drones closer than 2d at t = 0 would "collide" before anyone planned anything.
    for i in range(len(starts)):
        for j in range(i + 1, len(starts)):
            if np.linalg.norm(starts[i] - starts[j]) < 2 * radius:
                raise ScenarioError(
                    src, f"agents.explicit[{j}].start", f"closer than 2 * radius to agent {i}'s start"
                )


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
    fly the other way. Cross-section positions uniform within `margin` of the walls."""
    half_w = cfg.width / 2 - cfg.margin
    lo_z, hi_z = cfg.margin, cfg.height - cfg.margin
    if half_w <= 0 or hi_z <= lo_z:
        raise ScenarioError(src, "world.margin", "expected a margin smaller than half the cross-section")
    taken: list[np.ndarray] = []

    def draw(x: float) -> np.ndarray:
        for _ in range(20_000):
            p = np.array([x, rng.uniform(-half_w, half_w), rng.uniform(lo_z, hi_z)])
            if _well_separated(p, taken, agents.min_separation):
                taken.append(p)
                return p
        raise ScenarioError(
            src, "agents.min_separation", f"could not place {n} agents {agents.min_separation} m apart"
        )

    starts, goals = [], []
    for i in range(n):
        sign = -1.0 if (cfg.bidirectional and i % 2 == 1) else 1.0
        starts.append(draw(-sign * cfg.length / 2))
        goals.append(draw(sign * cfg.length / 2))
    return np.array(starts), np.array(goals)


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
) -> tuple[tuple[Obstacle, ...], float]:
    """Add obstacles (dynamic ones so that their share of the count tracks dynamic_fraction) until the
    Monte Carlo occupied fraction of the region at t = 0 reaches `density`; keep the last one only if
    that lands closer to the target. Returns the obstacles and the measured density."""
    samples = region.sample(n_samples, rng)
    samples = samples[np.argsort(samples[:, 0], kind="stable")]
    inside = np.zeros(n_samples, dtype=bool)
    count = 0
    obstacles: list[Obstacle] = []
    n_dynamic = 0
    fraction = 0.0
    failures = 0
    while fraction < density:
        dynamic = n_dynamic < dynamic_fraction * (len(obstacles) + 1) - 1e-9
        ob = make_dynamic() if dynamic else make_static()
        if ob is None or not _is_clear(ob, keep, clearance):
            failures += 1
            if failures > 50_000:
                raise ScenarioError(
                    src, "world.density", f"could not reach density {density} (got {fraction:.3f})"
                )
            continue
        hits = _inside_sorted(samples, ob, 0.0)
        fresh = hits[~inside[hits]]
        new_fraction = (count + len(fresh)) / n_samples
        if new_fraction >= density and abs(new_fraction - density) > abs(fraction - density) and obstacles:
            break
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
        inner = R - geometry.trefoil_reach(cfg.trefoil_width) - r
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
        m = geometry.trefoil_reach(cfg.trefoil_width) + r
        half = np.array([L / 2, W / 2, H / 2]) - m
        if np.any(half <= 0):
            return None
        c = np.array([0.0, 0.0, H / 2]) + rng_obs.uniform(-half, half)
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
    if cfg.walls:
        t = 0.05  # walls sit just outside the region so they never count towards its density
        obstacles += (
            Obstacle(shape="box", center=(0.0, -W / 2 - t, H / 2), half_size=(L / 2, t, H / 2 + 2 * t)),
            Obstacle(shape="box", center=(0.0, W / 2 + t, H / 2), half_size=(L / 2, t, H / 2 + 2 * t)),
            Obstacle(shape="box", center=(0.0, 0.0, -t), half_size=(L / 2, W / 2, t)),
            Obstacle(shape="box", center=(0.0, 0.0, H + t), half_size=(L / 2, W / 2, t)),
        )
    return GeneratedWorld(obstacles, starts, goals, region, density)


def _build_none(
    cfg: NoneConfig, agents: AgentsSpec, n: int, rng: np.random.Generator, src: str
) -> GeneratedWorld:
    starts, goals = _place(agents, n, rng, src, sphere=(cfg.radius, 90.0))
    return GeneratedWorld((), starts, goals, None, None)


GENERATORS: dict[str, Generator] = {
    "forest": Generator("forest", ForestConfig, ("antipodal_sphere", "explicit"), _build_forest),
    "corridor": Generator("corridor", CorridorConfig, ("corridor_ends", "explicit"), _build_corridor),
    "none": Generator("none", NoneConfig, ("antipodal_sphere", "explicit"), _build_none),
}


def get_generator(name: str) -> Generator:
    """The generator registered under `name`; the error lists the valid names."""
    try:
        return GENERATORS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown generator {name!r}; valid: {', '.join(sorted(GENERATORS))}") from None


# ---------------------------------------------------------------------------------------------
# Parsing and validation
# ---------------------------------------------------------------------------------------------


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys (PyYAML silently keeps the last one)."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate one scenario YAML file."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(src, "<file>", f"cannot read: {exc}") from exc
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ScenarioError(src, "<yaml>", f"not valid YAML: {exc}") from exc
    return parse_scenario(data, source=src)


class _Ctx:
    """The source name, so every error can say which file it is about."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, path: str, message: str) -> ScenarioError:
        return ScenarioError(self.source, path, message)

    def mapping(self, node: Any, path: str, allowed: Sequence[str], required: Sequence[str] = ()) -> dict:
        if not isinstance(node, Mapping):
            raise self.error(path, f"expected a mapping, got {_describe(node)}")
        for key in node:
            if key not in allowed:
                raise self.error(
                    _join(path, str(key)), f"unknown key; expected one of: {', '.join(sorted(allowed))}"
                )
        for key in required:
            if key not in node:
                raise self.error(_join(path, key), "missing required key")
        return dict(node)

    def number(self, node: Any, path: str, **bounds: float) -> float:
        if isinstance(node, bool) or not isinstance(node, int | float):
            raise self.error(path, f"expected a number{_bounds_text(bounds)}, got {_describe(node)}")
        x = float(node)
        if not math.isfinite(x) or not _in_bounds(x, bounds):
            raise self.error(path, f"expected a finite number{_bounds_text(bounds)}, got {node!r}")
        return x

    def integer(self, node: Any, path: str, **bounds: float) -> int:
        if isinstance(node, bool) or not isinstance(node, int):
            raise self.error(path, f"expected an integer{_bounds_text(bounds)}, got {_describe(node)}")
        if not _in_bounds(node, bounds):
            raise self.error(path, f"expected an integer{_bounds_text(bounds)}, got {node!r}")
        return int(node)

    def boolean(self, node: Any, path: str) -> bool:
        if not isinstance(node, bool):
            raise self.error(path, f"expected true or false, got {_describe(node)}")
        return node

    def string(self, node: Any, path: str, choices: Sequence[str] | None = None) -> str:
        if not isinstance(node, str) or not node:
            raise self.error(path, f"expected a non-empty string, got {_describe(node)}")
        if choices is not None and node not in choices:
            raise self.error(path, f"expected one of: {', '.join(choices)}, got {node!r}")
        return node

    def vector(self, node: Any, path: str, size: int = 3, **bounds: float) -> tuple[float, ...]:
        if isinstance(node, str | bytes) or not isinstance(node, Sequence) or len(node) != size:
            raise self.error(path, f"expected a list of {size} numbers, got {_describe(node)}")
        return tuple(self.number(x, f"{path}[{k}]", **bounds) for k, x in enumerate(node))

    def vec3_or_scalar(self, node: Any, path: str, **bounds: float) -> Vec3:
        if isinstance(node, int | float) and not isinstance(node, bool):
            x = self.number(node, path, **bounds)
            return (x, x, x)
        return self.vector(node, path, 3, **bounds)  # type: ignore[return-value]

    def sequence(self, node: Any, path: str) -> list:
        if isinstance(node, str | bytes) or not isinstance(node, Sequence):
            raise self.error(path, f"expected a list, got {_describe(node)}")
        return list(node)


def _join(path: str, key: str) -> str:
    return key if not path else f"{path}.{key}"


def _describe(node: Any) -> str:
    if isinstance(node, Mapping):
        return "a mapping"
    if isinstance(node, list | tuple):
        return f"a list of {len(node)}"
    if node is None:
        return "nothing (null)"
    return f"{type(node).__name__} {node!r}"


_BOUND_TEXT = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _bounds_text(bounds: Mapping[str, float]) -> str:
    parts = [f"{_BOUND_TEXT[k]} {v}" for k, v in bounds.items()]
    return "" if not parts else " " + " and ".join(parts)


def _in_bounds(x: float, bounds: Mapping[str, float]) -> bool:
    checks = {
        "gt": lambda b: x > b,
        "ge": lambda b: x >= b,
        "lt": lambda b: x < b,
        "le": lambda b: x <= b,
    }
    return all(checks[k](v) for k, v in bounds.items())


def parse_scenario(data: Any, source: str = "<memory>") -> Scenario:
    """Validate a scenario given as plain data (what YAML produced) into a `Scenario`."""
    ctx = _Ctx(source)
    top = ctx.mapping(
        data,
        "",
        allowed=(
            "version",
            "name",
            "seed",
            "dynamics",
            "limits",
            "sensing",
            "timeout_s",
            "world",
            "agents",
            "obstacles",
            "physics_dt",
            "ground_z",
            "faults",
        ),
        required=("name", "limits", "world", "agents"),
    )
    version = ctx.integer(top.get("version", SCHEMA_VERSION), "version", ge=1)
    if version > SCHEMA_VERSION:
        raise ctx.error("version", f"expected version <= {SCHEMA_VERSION} (this code), got {version}")
    limits = _parse_limits(ctx, top["limits"])
    world = _parse_world(ctx, top["world"])
    agents = _parse_agents(ctx, top["agents"], world)
    obstacles_node = ctx.sequence(top.get("obstacles", []) or [], "obstacles")
    return Scenario(
        name=ctx.string(top["name"], "name"),
        seed=ctx.integer(top.get("seed", 0), "seed", ge=0),
        dynamics=ctx.string(top.get("dynamics", "kinematic"), "dynamics", DYNAMICS),
        limits=limits,
        sensing=_parse_sensing(ctx, top.get("sensing", {})),
        timeout_s=ctx.number(top.get("timeout_s", 60.0), "timeout_s", gt=0),
        world=world,
        agents=agents,
        obstacles=tuple(_parse_obstacle(ctx, ob, f"obstacles[{k}]") for k, ob in enumerate(obstacles_node)),
        physics_dt=ctx.number(top.get("physics_dt", 0.01), "physics_dt", gt=0, le=0.1),
        ground_z=None if top.get("ground_z") is None else ctx.number(top["ground_z"], "ground_z"),
        faults=_parse_faults(ctx, top.get("faults")),
        version=version,
        source=source,
    )


def _parse_limits(ctx: _Ctx, node: Any) -> Limits:
    m = ctx.mapping(
        node, "limits", ("v_max", "a_max", "radius", "horizon"), ("v_max", "a_max", "radius", "horizon")
    )
    return Limits(
        v_max=ctx.vec3_or_scalar(m["v_max"], "limits.v_max", gt=0),
        a_max=ctx.vec3_or_scalar(m["a_max"], "limits.a_max", gt=0),
        radius=ctx.number(m["radius"], "limits.radius", gt=0),
        horizon=ctx.number(m["horizon"], "limits.horizon", gt=0),
    )


def _parse_sensing(ctx: _Ctx, node: Any) -> Sensing:
    m = ctx.mapping(node, "sensing", ("range", "rate_hz", "max_points", "rays"))
    d = Sensing()
    return Sensing(
        range=ctx.number(m.get("range", d.range), "sensing.range", gt=0),
        rate_hz=ctx.number(m.get("rate_hz", d.rate_hz), "sensing.rate_hz", gt=0),
        max_points=ctx.integer(m.get("max_points", d.max_points), "sensing.max_points", ge=1),
        rays=ctx.integer(m.get("rays", d.rays), "sensing.rays", ge=1),
    )


def _parse_config(ctx: _Ctx, cls: type, node: Mapping, path: str) -> Any:
    """Fill a generator config dataclass from a mapping, field by field, using its type hints and the
    bounds in its field metadata."""
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in node:
            continue
        fpath = _join(path, f.name)
        raw, hint, bounds = node[f.name], hints[f.name], dict(f.metadata)
        if hint is bool:
            values[f.name] = ctx.boolean(raw, fpath)
        elif hint is int:
            values[f.name] = ctx.integer(raw, fpath, **bounds)
        elif hint is float:
            values[f.name] = ctx.number(raw, fpath, **bounds)
        elif typing.get_origin(hint) is tuple:
            size = len(typing.get_args(hint))
            vec = ctx.vector(raw, fpath, size, **bounds)
            if size == 2 and vec[0] > vec[1]:
                raise ctx.error(fpath, f"expected a range [low, high] with low <= high, got {list(vec)}")
            values[f.name] = vec
        else:  # pragma: no cover - a config field type the parser does not know
            raise TypeError(f"unsupported config field type {hint} for {cls.__name__}.{f.name}")
    return cls(**values)


def _parse_world(ctx: _Ctx, node: Any) -> WorldSpec:
    if not isinstance(node, Mapping):
        raise ctx.error("world", f"expected a mapping, got {_describe(node)}")
    name = ctx.string(node.get("generator"), "world.generator")
    try:
        gen = get_generator(name)
    except ValueError as exc:
        raise ctx.error("world.generator", str(exc)) from None
    names = ["generator", *(f.name for f in dataclasses.fields(gen.config_type))]
    m = ctx.mapping(node, "world", names)
    return WorldSpec(generator=name, config=_parse_config(ctx, gen.config_type, m, "world"))


def _parse_agents(ctx: _Ctx, node: Any, world: WorldSpec) -> AgentsSpec:
    m = ctx.mapping(node, "agents", ("count", "placement", "explicit", "goal_tolerance", "min_separation"))
    gen = get_generator(world.generator)
    placement = ctx.string(m.get("placement", gen.placements[0]), "agents.placement", PLACEMENTS)
    if placement not in gen.placements:
        raise ctx.error(
            "agents.placement",
            f"generator {world.generator!r} supports {', '.join(gen.placements)}, got {placement!r}",
        )
    explicit: tuple[AgentEndpoints, ...] = ()
    if placement == "explicit":
        if "explicit" not in m:
            raise ctx.error("agents.explicit", "missing: placement explicit needs a list of {start, goal}")
        items = ctx.sequence(m["explicit"], "agents.explicit")
        if not items:
            raise ctx.error("agents.explicit", "expected at least one {start, goal}")
        eps = []
        for k, item in enumerate(items):
            p = f"agents.explicit[{k}]"
            e = ctx.mapping(item, p, ("start", "goal"), ("start", "goal"))
            eps.append(
                AgentEndpoints(ctx.vector(e["start"], f"{p}.start"), ctx.vector(e["goal"], f"{p}.goal"))
            )
        explicit = tuple(eps)
    elif "explicit" in m:
        raise ctx.error("agents.explicit", f"only allowed with placement explicit, not {placement!r}")
    if "count" in m:
        count = ctx.integer(m["count"], "agents.count", ge=1)
        if explicit and count != len(explicit):
            raise ctx.error(
                "agents.count", f"expected {len(explicit)} (the explicit list's length), got {count}"
            )
    elif explicit:
        count = len(explicit)
    else:
        raise ctx.error("agents.count", "missing required key")
    d = AgentsSpec(count=1, placement="explicit")
    return AgentsSpec(
        count=count,
        placement=placement,
        explicit=explicit,
        goal_tolerance=ctx.number(m.get("goal_tolerance", d.goal_tolerance), "agents.goal_tolerance", gt=0),
        min_separation=ctx.number(m.get("min_separation", d.min_separation), "agents.min_separation", ge=0),
    )


_SHAPE_KEYS = {
    "sphere": (("shape", "center", "radius", "motion"), ("center", "radius")),
    "cylinder": (
        ("shape", "center", "radius", "half_length", "axis", "motion"),
        ("center", "radius", "half_length"),
    ),
    "box": (("shape", "center", "half_size", "motion"), ("center", "half_size")),
}


def _parse_obstacle(ctx: _Ctx, node: Any, path: str) -> Obstacle:
    if not isinstance(node, Mapping):
        raise ctx.error(path, f"expected a mapping, got {_describe(node)}")
    shape = ctx.string(node.get("shape"), f"{path}.shape", SHAPES)
    allowed, required = _SHAPE_KEYS[shape]
    m = ctx.mapping(node, path, allowed, required)
    center = ctx.vector(m["center"], f"{path}.center")
    motion = None if m.get("motion") is None else _parse_motion(ctx, m["motion"], f"{path}.motion")
    if shape == "sphere":
        return Obstacle(shape, center, radius=ctx.number(m["radius"], f"{path}.radius", gt=0), motion=motion)
    if shape == "box":
        return Obstacle(
            shape, center, half_size=ctx.vector(m["half_size"], f"{path}.half_size", gt=0), motion=motion
        )
    axis = np.asarray(ctx.vector(m.get("axis", (0.0, 0.0, 1.0)), f"{path}.axis"))
    norm = float(np.linalg.norm(axis))
    if norm < 1e-9:
        raise ctx.error(f"{path}.axis", "expected a non-zero direction")
    return Obstacle(
        shape,
        center,
        radius=ctx.number(m["radius"], f"{path}.radius", gt=0),
        half_length=ctx.number(m["half_length"], f"{path}.half_length", gt=0),
        axis=_vec(axis / norm),
        motion=motion,
    )


def _parse_faults(ctx: _Ctx, node: Any) -> FaultPlan | None:
    """The optional `faults:` block, checked by the fault flags' own parsers (comms/faults.py), so that
    a value the flag refuses is refused here too, named `faults.<key>`."""
    if node is None:
        return None
    m = ctx.mapping(node, "faults", tuple(FAULT_FILE_KEYS))
    try:
        return FaultPlan.from_mapping(m)
    except FaultFieldError as err:
        raise ctx.error(_join("faults", err.key) if err.key else "faults", err.detail) from None


def _parse_motion(ctx: _Ctx, node: Any, path: str) -> Motion:
    m = ctx.mapping(node, path, ("kind", "width", "speed", "phase"), ("kind", "speed"))
    return Motion(
        kind=ctx.string(m["kind"], f"{path}.kind", MOTION_KINDS),
        speed=ctx.number(m["speed"], f"{path}.speed", gt=0),
        width=ctx.number(m.get("width", 1.0), f"{path}.width", gt=0),
        phase=ctx.number(m.get("phase", 0.0), f"{path}.phase"),
    )


# ---------------------------------------------------------------------------------------------
# Writing the same format back
# ---------------------------------------------------------------------------------------------


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain data (YAML/JSON-ready) that `parse_scenario` reads back into an equal Scenario."""
    world: dict[str, Any] = {"generator": scenario.world.generator}
    for f in dataclasses.fields(scenario.world.config):
        v = getattr(scenario.world.config, f.name)
        world[f.name] = list(v) if isinstance(v, tuple) else v
    agents: dict[str, Any] = {
        "count": scenario.agents.count,
        "placement": scenario.agents.placement,
        "goal_tolerance": scenario.agents.goal_tolerance,
        "min_separation": scenario.agents.min_separation,
    }
    if scenario.agents.explicit:
        agents["explicit"] = [
            {"start": list(e.start), "goal": list(e.goal)} for e in scenario.agents.explicit
        ]
    out: dict[str, Any] = {
        "version": scenario.version,
        "name": scenario.name,
        "seed": scenario.seed,
        "dynamics": scenario.dynamics,
        "limits": {
            "v_max": list(scenario.limits.v_max),
            "a_max": list(scenario.limits.a_max),
            "radius": scenario.limits.radius,
            "horizon": scenario.limits.horizon,
        },
        "sensing": dataclasses.asdict(scenario.sensing),
        "timeout_s": scenario.timeout_s,
        "physics_dt": scenario.physics_dt,
        "world": world,
        "agents": agents,
        "obstacles": [obstacle_to_dict(ob) for ob in scenario.obstacles],
    }
    if scenario.ground_z is not None:  # written only when set, so files without a ground stay as they were
        out["ground_z"] = scenario.ground_z
    if scenario.faults is not None:  # likewise
        out["faults"] = scenario.faults.to_dict()
    return out


def obstacle_to_dict(ob: Obstacle) -> dict:
    """One obstacle in the scenario-file format (None fields left out)."""
    out: dict[str, Any] = {"shape": ob.shape, "center": list(ob.center)}
    for name in ("radius", "half_length"):
        if getattr(ob, name) is not None:
            out[name] = getattr(ob, name)
    for name in ("axis", "half_size"):
        if getattr(ob, name) is not None:
            out[name] = list(getattr(ob, name))
    if ob.motion is not None:
        out["motion"] = dataclasses.asdict(ob.motion)
    return out


def _vec(x: Any) -> Vec3:
    a = np.asarray(x, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))
