"""Scenario files: the strict YAML loader (duplicate keys are errors), `load_scenario` and
`parse_scenario`, which validate plain data into the dataclasses of comms/scenario_schema.py, and
`scenario_to_dict` / `obstacle_to_dict`, which write a scenario back in the same format. Errors are
`ScenarioError`s naming the file, the field path (`obstacles[2].motion.speed`) and what was expected;
unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from comms.faults import FAULT_FILE_KEYS, FaultFieldError, FaultPlan
from comms.scenario_schema import (
    DYNAMICS,
    MOTION_KINDS,
    PLACEMENTS,
    SCHEMA_VERSION,
    SHAPES,
    AgentEndpoints,
    AgentsSpec,
    Limits,
    Motion,
    Obstacle,
    Scenario,
    ScenarioError,
    Sensing,
    Vec3,
    WorldSpec,
    _vec,
    generator_format,
)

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
        gen = generator_format(name)
    except ValueError as exc:
        raise ctx.error("world.generator", str(exc)) from None
    names = ["generator", *(f.name for f in dataclasses.fields(gen.config_type))]
    m = ctx.mapping(node, "world", names)
    return WorldSpec(generator=name, config=_parse_config(ctx, gen.config_type, m, "world"))


def _parse_agents(ctx: _Ctx, node: Any, world: WorldSpec) -> AgentsSpec:
    m = ctx.mapping(node, "agents", ("count", "placement", "explicit", "goal_tolerance", "min_separation"))
    gen = generator_format(world.generator)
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
