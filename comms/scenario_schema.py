"""The scenario schema: the format's constants, `ScenarioError`, and the frozen dataclasses a validated
scenario file becomes (limits, sensing, obstacles and their motion, agents, the generator configs with the
bounds the parser checks, and `GENERATOR_FORMATS`: each generator's config type and placements). Plain data
and the obstacle's geometry only: parsing is in comms/scenario_files.py; the generators that build a world
from a config are in world/generators.py, `expand` in world/scenarios.py. The scenario file is a contract
between the world, the agents and the launchers (docs/scenarios.md), so it stands on the lowest floor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from comms import obstacle_geometry
from comms.faults import FaultPlan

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
        return obstacle_geometry.trefoil_offset(self.width, self.speed, self.phase, t)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        return obstacle_geometry.trefoil_velocity(self.width, self.speed, self.phase, t)

    def reach(self) -> float:
        return obstacle_geometry.trefoil_reach(self.width)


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
        return obstacle_geometry.shape_sdf(
            points,
            self.shape,
            self.position(t),
            radius=self.radius,
            half_length=self.half_length,
            axis=None if self.axis is None else np.asarray(self.axis),
            half_size=None if self.half_size is None else np.asarray(self.half_size),
        )

    def bounding_radius(self) -> float:
        return obstacle_geometry.shape_bounding_radius(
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
    # Walls close the passage on all six sides (thin boxes just outside the region): side walls,
    # floor, ceiling, and end walls `end_space` behind the start and goal faces, so no drone can fly
    # round the outside.
    walls: bool = True
    end_space: float = _bounded(1.0, gt=0)
    # Starts/goals keep this from the side walls, floor and ceiling (and from the end walls: at most
    # end_space), checked once the walls exist.
    margin: float = _bounded(1.0, ge=0)
    # The closed passage stays passable: a static pillar that would leave no route keeping this much
    # from every wall and pillar (to 0.1 m) end to end is not placed (0: no such check). Moving
    # obstacles do not count.
    passage_clearance: float = _bounded(0.6, ge=0)
    bidirectional: bool = True  # odd-numbered drones fly the other way
    density_samples: int = _bounded(100_000, ge=1000)


@dataclass(frozen=True)
class NoneConfig:
    """No obstacles. `radius` is used only by the antipodal_sphere placement."""

    radius: float = _bounded(10.0, gt=0)


GeneratorConfig = ForestConfig | CorridorConfig | NoneConfig


@dataclass(frozen=True)
class GeneratorFormat:
    """What a scenario file may say about a generator: the typed config of its `world:` block and the
    agent placements it supports (the first is the default). The generator itself (world/generators.py)
    builds a world from that config."""

    name: str
    config_type: type
    placements: tuple[str, ...]


GENERATOR_FORMATS: dict[str, GeneratorFormat] = {
    "forest": GeneratorFormat("forest", ForestConfig, ("antipodal_sphere", "explicit")),
    "corridor": GeneratorFormat("corridor", CorridorConfig, ("corridor_ends", "explicit")),
    "none": GeneratorFormat("none", NoneConfig, ("antipodal_sphere", "explicit")),
}


def generator_format(name: str) -> GeneratorFormat:
    """The format of the generator named `name`; the error lists the valid names."""
    try:
        return GENERATOR_FORMATS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown generator {name!r}; valid: {', '.join(sorted(GENERATOR_FORMATS))}"
        ) from None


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


def _vec(x: Any) -> Vec3:
    a = np.asarray(x, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))
