"""Scenarios, the world's entry point: `expand` turns a validated scenario (generator + seed + agent
count) into the concrete obstacles and agent starts/goals (`ExpandedScenario`) that `world.model`
builds and `world.sim.World` flies. No MuJoCo here. The parts live in comms/scenario_schema.py (the
dataclasses), comms/scenario_files.py (loading and validation: the file format, which the agents read
too) and world/generators.py; their names are re-exported here, so that the world and the launchers reach
all of them with `from world.scenarios import ...` (agent/ imports them from comms/).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from comms.scenario_files import load_scenario, obstacle_to_dict, parse_scenario, scenario_to_dict
from comms.scenario_schema import (
    DYNAMICS,
    MOTION_KINDS,
    PLACEMENTS,
    SCHEMA_VERSION,
    SHAPES,
    AgentEndpoints,
    AgentsSpec,
    CorridorConfig,
    ForestConfig,
    GeneratorConfig,
    Limits,
    Motion,
    NoneConfig,
    Obstacle,
    Scenario,
    ScenarioError,
    Sensing,
    Vec3,
    WorldSpec,
    _vec,
)
from world.generators import (
    GENERATORS,
    GeneratedWorld,
    Generator,
    Region,
    get_generator,
    measure_density,
    occupied,
)

__all__ = [
    "DYNAMICS",
    "GENERATORS",
    "MOTION_KINDS",
    "PLACEMENTS",
    "SCHEMA_VERSION",
    "SHAPES",
    "AgentEndpoints",
    "AgentsSpec",
    "CorridorConfig",
    "ExpandedScenario",
    "ForestConfig",
    "GeneratedWorld",
    "Generator",
    "GeneratorConfig",
    "Limits",
    "Motion",
    "NoneConfig",
    "Obstacle",
    "Region",
    "Scenario",
    "ScenarioError",
    "Sensing",
    "Vec3",
    "WorldSpec",
    "expand",
    "get_generator",
    "load_scenario",
    "measure_density",
    "obstacle_to_dict",
    "occupied",
    "parse_scenario",
    "scenario_to_dict",
]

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
