"""Shared helpers for the world tests: a minimal valid scenario dict and world builders. (A plain module
with a unique name rather than conftest.py, so that `import` cannot pick up another folder's conftest.)"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from world.scenarios import expand, parse_scenario
from world.sim import World

REPO = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO / "scenarios"

BASE: dict[str, Any] = {
    "name": "unit",
    "seed": 0,
    "dynamics": "kinematic",
    "limits": {"v_max": [3.5, 3.5, 3.5], "a_max": [20.0, 20.0, 9.6], "radius": 0.15, "horizon": 1.0},
    "sensing": {"range": 4.0, "rate_hz": 15, "max_points": 1500},
    "timeout_s": 60,
    "world": {"generator": "none"},
    "agents": {"placement": "explicit", "explicit": [{"start": [0, 0, 0], "goal": [5, 0, 0]}]},
}


def scenario_dict(**overrides: Any) -> dict[str, Any]:
    """A deep copy of BASE with top-level keys replaced."""
    d = copy.deepcopy(BASE)
    d.update(copy.deepcopy(overrides))
    return d


def make_world(
    endpoints: list[tuple[list[float], list[float]]], obstacles: list[dict] | None = None, **overrides: Any
) -> World:
    """A world with no generator, explicit agents and obstacles."""
    d = scenario_dict(
        agents={"placement": "explicit", "explicit": [{"start": s, "goal": g} for s, g in endpoints]},
        obstacles=obstacles or [],
        **overrides,
    )
    return World(expand(parse_scenario(d)))
