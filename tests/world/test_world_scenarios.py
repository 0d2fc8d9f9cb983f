"""Scenario files: validation errors name the file and field, generators, density, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from world_test_helpers import SCENARIO_DIR, scenario_dict

from comms import obstacle_geometry
from world.scenarios import (
    GENERATORS,
    CorridorConfig,
    ForestConfig,
    NoneConfig,
    ScenarioError,
    expand,
    get_generator,
    load_scenario,
    measure_density,
    parse_scenario,
    scenario_to_dict,
)

SHIPPED = sorted(SCENARIO_DIR.glob("*.yaml"))


def test_the_paper_scenarios_are_shipped():
    names = {p.stem for p in SHIPPED}
    for expected in (
        "forest-d10-n8",
        "corridor-d10-n8",
        "forest-d10-n8-crazyflie",
        "corridor-d10-n8-crazyflie",
        "empty-crossing",
        "collide",
        "default",
    ):
        assert expected in names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_expands(path):
    sc = load_scenario(path)
    ex = expand(sc)
    assert ex.n_agents == sc.agents.count
    assert ex.starts.shape == ex.goals.shape == (sc.agents.count, 3)
    assert np.all(np.isfinite(ex.starts)) and np.all(np.isfinite(ex.goals))
    if ex.region is not None:
        assert abs(ex.density - sc.world.config.density) < 0.01


def test_paper_training_setting_values():
    sc = load_scenario(SCENARIO_DIR / "forest-d10-n8.yaml")
    assert sc.limits.v_max == (3.5, 3.5, 3.5) and sc.limits.a_max == (20.0, 20.0, 9.6)
    assert (sc.limits.radius, sc.limits.horizon) == (0.15, 1.0)
    assert (sc.sensing.range, sc.sensing.rate_hz, sc.sensing.max_points) == (4.0, 15, 1500)
    assert isinstance(sc.world.config, ForestConfig)
    assert (sc.world.config.radius, sc.world.config.density, sc.world.config.dynamic_fraction) == (
        10.0,
        0.1,
        0.5,
    )
    cf = load_scenario(SCENARIO_DIR / "forest-d10-n8-crazyflie.yaml")
    assert cf.dynamics == "crazyflie" and cf.limits.v_max == (1.0, 1.0, 1.0) and cf.limits.horizon == 3.0
    assert cf.world.config.obstacle_speed == 1.0


# --- validation errors -------------------------------------------------------------------------


def _error(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, source="test.yaml")
    return info.value


def test_unknown_top_level_key_is_an_error():
    err = _error(scenario_dict(sensnig={"range": 4.0}))
    assert err.field_path == "sensnig" and "unknown key" in str(err) and "sensing" in str(err)
    assert str(err).startswith("test.yaml: sensnig:")


def test_unknown_nested_key_names_the_path():
    obstacles = [
        {"shape": "sphere", "center": [0, 0, 5], "radius": 0.5},
        {"shape": "box", "center": [0, 3, 0], "half_size": [1, 1, 1]},
        {
            "shape": "sphere",
            "center": [0, 5, 0],
            "radius": 0.5,
            "motion": {"kind": "trefoil", "speed": 1, "sped": 2},
        },
    ]
    err = _error(scenario_dict(obstacles=obstacles))
    assert err.field_path == "obstacles[2].motion.sped"


def test_wrong_type_names_field_and_expectation():
    obstacles = [
        {"shape": "sphere", "center": [0, 5, 0], "radius": 0.5, "motion": {"kind": "trefoil", "speed": -1}}
    ]
    err = _error(scenario_dict(obstacles=obstacles))
    assert err.field_path == "obstacles[0].motion.speed" and "> 0" in str(err)
    d = scenario_dict()
    d["limits"]["radius"] = "big"
    err = _error(d)
    assert err.field_path == "limits.radius" and "expected a number" in str(err)
    d = scenario_dict()
    d["sensing"]["max_points"] = 1500.5
    assert _error(d).field_path == "sensing.max_points"
    assert _error(scenario_dict(seed=True)).field_path == "seed"  # a bool is not an integer


def test_bad_shape_vectors():
    d = scenario_dict()
    d["limits"]["v_max"] = [3.5, 3.5]
    err = _error(d)
    assert err.field_path == "limits.v_max" and "3 numbers" in str(err)
    err = _error(scenario_dict(obstacles=[{"shape": "sphere", "center": [0, 0], "radius": 1}]))
    assert err.field_path == "obstacles[0].center"
    err = _error(scenario_dict(obstacles=[{"shape": "cylinder", "center": [0, 0, 0], "radius": 1}]))
    assert err.field_path == "obstacles[0].half_length" and "missing" in str(err)
    err = _error(scenario_dict(obstacles=[{"shape": "cone", "center": [0, 0, 0]}]))
    assert err.field_path == "obstacles[0].shape" and "sphere" in str(err)
    err = _error(
        scenario_dict(obstacles=[{"shape": "box", "center": [0, 0, 0], "half_size": [1, 1, 1], "radius": 2}])
    )
    assert err.field_path == "obstacles[0].radius"  # a key that this shape does not have
    d = scenario_dict()
    d["agents"]["explicit"][0]["goal"] = [1, 2, "x"]
    assert _error(d).field_path == "agents.explicit[0].goal[2]"


def test_missing_required_and_version():
    d = scenario_dict()
    del d["limits"]
    assert _error(d).field_path == "limits"
    assert parse_scenario(scenario_dict()).version == 1  # missing version reads as 1
    err = _error(scenario_dict(version=2))
    assert err.field_path == "version" and "<= 1" in str(err)


def test_generator_registry_and_its_config():
    err = _error(scenario_dict(world={"generator": "jungle"}))
    assert err.field_path == "world.generator"
    for name in ("corridor", "forest", "none"):
        assert name in str(err)
    err = _error(scenario_dict(world={"generator": "forest", "densty": 0.1}))
    assert err.field_path == "world.densty" and "density" in str(err)
    err = _error(scenario_dict(world={"generator": "forest", "density": 0.9}))
    assert err.field_path == "world.density"
    err = _error(scenario_dict(world={"generator": "forest", "static_radius": [0.5, 0.2]}))
    assert err.field_path == "world.static_radius"
    with pytest.raises(ValueError, match="valid: corridor, forest, none"):
        get_generator("jungle")
    assert isinstance(GENERATORS["forest"].default_config(), ForestConfig)
    assert isinstance(GENERATORS["corridor"].default_config(), CorridorConfig)
    assert isinstance(GENERATORS["none"].default_config(), NoneConfig)


def test_placement_must_suit_the_generator():
    err = _error(
        scenario_dict(world={"generator": "forest"}, agents={"count": 4, "placement": "corridor_ends"})
    )
    assert err.field_path == "agents.placement" and "antipodal_sphere" in str(err)
    err = _error(
        scenario_dict(
            agents={
                "count": 3,
                "placement": "explicit",
                "explicit": [{"start": [0, 0, 0], "goal": [1, 1, 1]}],
            }
        )
    )
    assert err.field_path == "agents.count"


def test_file_errors_name_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    d = scenario_dict()
    d["timeout_s"] = "soon"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(ScenarioError, match=r"broken\.yaml: timeout_s: expected a number"):
        load_scenario(path)
    path.write_text("name: a\nname: b\n")
    with pytest.raises(ScenarioError, match="duplicate key"):
        load_scenario(path)


def test_round_trip_through_plain_data():
    sc = load_scenario(SCENARIO_DIR / "corridor-d10-n8.yaml")
    again = parse_scenario(yaml.safe_load(yaml.safe_dump(scenario_to_dict(sc))))
    assert again == sc
    ex = expand(sc)
    frozen = ex.to_scenario()
    ex2 = expand(parse_scenario(scenario_to_dict(frozen)))
    assert ex2.obstacles == ex.obstacles
    np.testing.assert_array_equal(ex2.starts, ex.starts)
    np.testing.assert_array_equal(ex2.goals, ex.goals)


# --- generators --------------------------------------------------------------------------------


def _forest(density: float = 0.10, n: int = 8, **cfg) -> dict:
    return scenario_dict(
        world={"generator": "forest", "density": density, **cfg},
        agents={"count": n, "placement": "antipodal_sphere"},
    )


@pytest.mark.parametrize("density", [0.05, 0.10, 0.25])
def test_forest_density_within_one_point(density):
    ex = expand(parse_scenario(_forest(density, n=25 if density > 0.2 else 8)))
    # An independent Monte Carlo measure (other samples, 4x as many) of the definition in world/README.md.
    measured = measure_density(ex.obstacles, ex.region, n_samples=400_000, seed=12345)
    assert abs(measured - density) < 0.01
    assert abs(ex.density - density) < 0.005


@pytest.mark.parametrize(
    "density, n", [(0.10, 8), (0.25, 25)]
)  # the paper's range reaches 25 % and 25 drones
def test_corridor_density_within_one_point_walls_excluded(density, n):
    sc = parse_scenario(
        scenario_dict(
            world={"generator": "corridor", "density": density},
            agents={"count": n, "placement": "corridor_ends"},
        )
    )
    ex = expand(sc)
    assert abs(measure_density(ex.obstacles, ex.region, n_samples=400_000, seed=3) - density) < 0.01
    walls = [ob for ob in ex.obstacles if ob.shape == "box"]
    assert len(walls) == 6  # side walls, floor, ceiling and the two end walls
    horizontal = [ob for ob in ex.obstacles if ob.shape == "cylinder" and ob.axis == (0.0, 1.0, 0.0)]
    vertical = [ob for ob in ex.obstacles if ob.shape == "cylinder" and ob.axis == (0.0, 0.0, 1.0)]
    assert horizontal and vertical
    # Drones fly end to end, alternately in both directions.
    assert np.all(np.abs(np.abs(ex.starts[:, 0]) - 10.0) < 1e-9)
    np.testing.assert_allclose(ex.goals[:, 0], -ex.starts[:, 0])
    assert ex.starts[0, 0] < 0 < ex.starts[1, 0]


def test_forest_is_half_dynamic_on_trefoils_with_speed_cap():
    ex = expand(parse_scenario(_forest(0.10, obstacle_speed=2.0)))
    dynamic = [ob for ob in ex.obstacles if ob.is_dynamic]
    assert abs(len(dynamic) - len(ex.obstacles) / 2) <= 1
    for ob in dynamic:
        assert ob.motion.kind == "trefoil" and ob.motion.width == 1.0 and 1.0 <= ob.motion.speed <= 2.0


def test_obstacles_clear_of_starts_and_goals_at_all_times():
    ex = expand(parse_scenario(_forest(0.10, n=16)))
    keep = np.concatenate([ex.starts, ex.goals])
    clearance = ex.scenario.world.config.clearance
    for ob in ex.obstacles:
        for t in np.linspace(0.0, 10.0, 41):
            assert ob.sdf(keep, t).min() >= clearance - 1e-9


def test_antipodal_placement_on_the_sphere():
    ex = expand(parse_scenario(_forest(0.05, n=16)))
    np.testing.assert_allclose(np.linalg.norm(ex.starts, axis=1), 10.0)
    np.testing.assert_allclose(ex.goals, -ex.starts)
    pts = np.concatenate([ex.starts, ex.goals])
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
    assert dist.min() >= ex.scenario.agents.min_separation


def test_expand_is_deterministic_per_seed_and_count():
    sc = parse_scenario(_forest(0.05))
    a, b = expand(sc, seed=3), expand(sc, seed=3)
    assert a.obstacles == b.obstacles
    np.testing.assert_array_equal(a.starts, b.starts)
    c = expand(sc, seed=4)
    assert c.obstacles != a.obstacles
    d = expand(sc, n_agents=12, seed=3)
    assert d.n_agents == 12 and d.seed == 3
    assert not a.starts.flags.writeable


def test_explicit_count_override_must_match():
    sc = parse_scenario(scenario_dict())
    with pytest.raises(ScenarioError, match="agents.count"):
        expand(sc, n_agents=2)


def test_trefoil_width_and_speed_cap():
    width, speed = 1.0, 2.0
    t = np.linspace(0.0, 20.0, 200_001)
    p = obstacle_geometry.trefoil_offset(width, speed, 0.3, t)
    assert abs((p.max(axis=0) - p.min(axis=0)).max() - width) < 1e-6
    np.testing.assert_allclose(p.max(axis=0) + p.min(axis=0), 0.0, atol=1e-6)  # centred on its centre
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / (t[1] - t[0])
    assert abs(v.max() - speed) < 1e-3
    v_analytic = np.linalg.norm(obstacle_geometry.trefoil_velocity(width, speed, 0.3, t), axis=1)
    assert abs(v_analytic.max() - speed) < 1e-6


def test_configs_are_frozen():
    cfg = ForestConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.density = 0.2  # type: ignore[misc]


DESIGN_EXAMPLE = """
name: forest-d10-n8
seed: 0
dynamics: kinematic          # kinematic (perfect tracker) | crazyflie
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 60
world:                        # a generator and its parameters ...
  generator: forest           # forest | corridor | none
  radius: 10.0
  density: 0.10
  dynamic_fraction: 0.5
agents:                       # ... or explicit starts and goals
  count: 8
  placement: antipodal_sphere # antipodal_sphere | corridor_ends | explicit
obstacles:                    # explicit obstacles, added to whatever the generator makes
  - {shape: cylinder, center: [0, 0, 0], radius: 0.3, half_length: 5.0, axis: [0, 0, 1]}
  - {shape: box, center: [2, 0, 1], half_size: [0.5, 0.5, 0.5]}
  - {shape: sphere, center: [1, 1, 1], radius: 0.4,
     motion: {kind: trefoil, width: 1.0, speed: 2.0, phase: 0.0}}
"""


def test_the_design_md_example_parses(tmp_path):
    path = tmp_path / "design.yaml"
    path.write_text(DESIGN_EXAMPLE)
    ex = expand(load_scenario(path))
    assert ex.obstacles[-3:] == load_scenario(path).obstacles  # explicit ones appended to the generated
    assert ex.obstacles[-1].motion.speed == 2.0 and ex.obstacles[-3].axis == (0.0, 0.0, 1.0)


# --- the faults: block (launch/swarm.py injects it; comms/faults.py parses it) ---------------------


GOOD_FAULTS = {
    "delay_ms": 50,
    "jitter_ms": 10,
    "loss": 0.1,
    "loss_burst": 4,
    "keys": ["traj", "layer"],
    "seed": 7,
    "partitions": ["0-3|4-7@5:10"],
    "kill": ["3@5.0"],
    "stop": ["2@4:3"],
    "kill_world": 20.0,
    "kill_random": "0.25",
}


def test_a_faults_block_reads_into_the_flags_specs_and_back():
    from comms.faults import GilbertElliott, KillRandomSpec, KillSpec, Partition, StopSpec

    sc = parse_scenario(scenario_dict(faults=GOOD_FAULTS))
    f = sc.faults
    assert (f.delay_ms, f.jitter_ms, f.loss, f.loss_burst, f.seed, f.kill_world) == (
        50.0,
        10.0,
        0.1,
        4.0,
        7,
        20.0,
    )
    assert f.keys == ("layer", "traj")  # FAULT_CLASSES order, as --fault-keys gives it
    assert f.partitions == (Partition.parse("0-3/4-7@5:10"),)
    assert f.kill == (KillSpec(3, 5.0),) and f.stop == (StopSpec(2, 4.0, 3.0),)
    assert f.kill_random == KillRandomSpec(0.25)  # the flag's default window
    # The network part is the FaultConfig the flags would give (--loss 0.1 --loss-burst 4 ...).
    config = f.network_config(default_seed=0, tick_hz=15.0)
    assert config.seed == 7 and set(config.per_class) == {"layer", "traj"}
    assert config.per_class["traj"].gilbert_elliott == GilbertElliott.from_mean(0.1, 4)
    assert config.per_class["traj"].delay_ms == 50.0 and config.partitions == f.partitions
    again = parse_scenario(yaml.safe_load(yaml.safe_dump(scenario_to_dict(sc))))
    assert again == sc and again.faults == f
    # No block (or an empty one): nothing; a block is compared with the rest of the scenario.
    plain = parse_scenario(scenario_dict())
    assert plain.faults is None and "faults" not in scenario_to_dict(
        plain
    )  # files without one stay as they were
    assert parse_scenario(scenario_dict(faults=None)).faults is None
    assert parse_scenario(scenario_dict(faults={})).faults.empty
    assert parse_scenario(scenario_dict(faults={"gilbert_elliott": "0.05,0.5", "kill_random": 0.5})) != sc


def test_the_shipped_fault_scenario_writes_a_delay_loss_a_stop_and_a_kill():
    sc = load_scenario(SCENARIO_DIR / "faults-crossing.yaml")
    f = sc.faults
    assert f.delay_ms > 0 and f.loss > 0 and len(f.stop) == 1 and len(f.kill) == 1
    assert 4 <= sc.agents.count <= 8 and sc.world.generator == "none"
    assert max(s.agent for s in (*f.kill, *f.stop)) < sc.agents.count


@pytest.mark.parametrize(
    "faults, field_path, message",
    [
        ({"dealy_ms": 50}, "faults.dealy_ms", "unknown key; expected one of: delay_ms"),
        ({"delay_ms": -5}, "faults.delay_ms", "a delay must be >= 0 ms"),
        ({"delay_ms": "50"}, "faults.delay_ms", "expected a number, got str"),
        ({"jitter_ms": True}, "faults.jitter_ms", "expected a number, got bool"),
        ({"loss": 1.5}, "faults.loss", "in [0, 1]"),
        ({"loss_burst": 3}, "faults.loss_burst", "needs loss"),
        ({"loss": 0.1, "loss_burst": 0.5}, "faults.loss_burst", "at least 1 message"),
        ({"loss": 0.9, "loss_burst": 1}, "faults.loss_burst", "impossible"),
        ({"gilbert_elliott": "0.1"}, "faults.gilbert_elliott", "P_BAD,P_GOOD"),
        ({"gilbert_elliott": "0.1,0"}, "faults.gilbert_elliott", "must be > 0"),
        ({"gilbert_elliott": "0.1,0.5", "loss": 0.1}, "faults.gilbert_elliott", "a loss model of its own"),
        ({"keys": ["traj", "lidar"]}, "faults.keys", "among layer, traj, scan; got lidar"),
        ({"keys": []}, "faults.keys", "at least one"),
        ({"seed": 1.5}, "faults.seed", "expected an integer"),
        ({"partitions": "0-3|4-7@5:10"}, "faults.partitions", "expected a list of GROUPS@START:DURATION"),
        ({"partitions": ["0-3"]}, "faults.partitions[0]", "GROUPS@START:DURATION"),
        ({"partitions": ["1@0:1", "0-3|2-5@1:1"]}, "faults.partitions[1]", "in two groups"),
        ({"kill": ["1@1", "2@x"]}, "faults.kill[1]", "expected ID@SECONDS"),
        ({"kill": [3]}, "faults.kill[0]", "expected a string ID@SECONDS, got int"),
        ({"stop": ["2@4:0"]}, "faults.stop[0]", "positive duration"),
        ({"stop": ["2@4"]}, "faults.stop[0]", "ID@SECONDS:DURATION"),
        ({"kill_world": -1}, "faults.kill_world", "sim seconds >= 0"),
        ({"kill_random": "1.5"}, "faults.kill_random", "FRACTION must be in (0, 1]"),
        ({"kill_random": "0.25@3:1"}, "faults.kill_random", "FROM <= TO"),
        ([{"delay_ms": 5}], "faults", "expected a mapping"),
    ],
)
def test_a_bad_faults_field_is_named(faults, field_path, message):
    err = _error(scenario_dict(faults=faults))
    assert err.field_path == field_path, str(err)
    assert message in err.detail, str(err)
    assert str(err).startswith(f"test.yaml: {field_path}: ")


def _corridor(**world):
    return parse_scenario(
        scenario_dict(
            world={"generator": "corridor", "density": 0.10, **world},
            agents={"count": 8, "placement": "corridor_ends", "min_separation": 0.6},
        )
    )


def test_corridor_is_closed_on_all_six_sides():
    """Rays from the corridor's middle in every direction hit a wall within the flight space: no way
    round the outside (the region is 20 x 8 x 4 m, end walls 1 m behind the start and goal faces)."""
    ex = expand(_corridor(density=0.0), seed=3)
    walls = [ob for ob in ex.obstacles if ob.shape == "box"]
    assert len(walls) == 6
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = np.array([0.0, 0.0, 2.0])
    steps = np.arange(0.0, 13.0, 0.02)
    for d in directions:
        ray = origin + steps[:, None] * d
        inside_a_wall = np.min([w.sdf(ray) for w in walls], axis=0) <= 0
        assert inside_a_wall.any(), d
        first = ray[np.argmax(inside_a_wall)]
        assert abs(first[0]) <= 11.0 + 0.03 and abs(first[1]) <= 4.0 + 0.03
        assert -0.03 <= first[2] <= 4.03


@pytest.mark.parametrize("seed", [1000, 1001, 1002])
def test_corridor_starts_and_goals_clear_of_every_surface_and_each_other(seed):
    ex = expand(_corridor(), seed=seed)
    keep = np.concatenate([ex.starts, ex.goals])
    static = [ob for ob in ex.obstacles if not ob.is_dynamic]
    assert np.min([ob.sdf(keep) for ob in static]) >= 1.0 - 1e-9  # walls included
    for ob in ex.obstacles:
        if ob.is_dynamic:  # over its whole trefoil
            reach = ob.motion.reach() + ob.bounding_radius()
            assert np.min(np.linalg.norm(keep - np.asarray(ob.center), axis=1)) - reach >= 1.0 - 1e-9
    gaps = np.linalg.norm(keep[:, None] - keep[None], axis=-1) + 99 * np.eye(len(keep))
    assert gaps.min() >= 0.6


def test_corridor_refuses_end_space_shorter_than_the_margin():
    with pytest.raises(ScenarioError, match="end_space"):
        expand(_corridor(end_space=0.5, margin=1.0))


def test_sixteen_drones_fit_on_the_corridor_faces():
    sc = parse_scenario(
        scenario_dict(
            world={"generator": "corridor", "density": 0.10},
            agents={"count": 16, "placement": "corridor_ends", "min_separation": 0.8},
        )
    )
    for seed in range(1000, 1025):  # one of these failed before a crowded face was started over
        assert expand(sc, seed=seed).n_agents == 16


def passage_bottleneck(ex, h=0.1):
    """The largest clearance c such that the points (on an h grid) at least c from every static
    surface join the space behind the start face to the space behind the goal face: an independent
    measure, with the exact distances, of what the corridor's passage keeper guarantees."""
    from scipy import ndimage

    static = [ob for ob in ex.obstacles if not ob.is_dynamic]
    xs, ys, zs = np.arange(-10.95, 10.96, h), np.arange(-3.95, 3.96, h), np.arange(0.05, 3.96, h)
    x, y, z = np.meshgrid(xs, ys, zs, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    d = np.min([ob.sdf(points) for ob in static], axis=0).reshape(x.shape)
    lo, hi = 0.0, 2.0
    for _ in range(10):
        c = (lo + hi) / 2
        labels, _ = ndimage.label(d >= c)
        start, goal = np.unique(labels[xs < -10]), np.unique(labels[xs > 10])
        joined = np.intersect1d(start[start > 0], goal[goal > 0]).size > 0
        lo, hi = (c, hi) if joined else (lo, c)
    return lo


@pytest.mark.parametrize("density, n", [(0.10, 8), (0.25, 25)])
def test_the_closed_corridor_keeps_a_passage(density, n):
    sc = parse_scenario(
        scenario_dict(
            world={"generator": "corridor", "density": density},
            agents={"count": n, "placement": "corridor_ends", "min_separation": 0.6},
        )
    )
    ex = expand(sc, seed=1001)
    assert abs(ex.density - density) < 0.005  # the keeper still reaches the density
    # 0.6 m asked, 0.1 m lost to the keeper's 0.2 m voxels, 0.05 m to this measure's grid.
    assert passage_bottleneck(ex) >= 0.6 - 0.1 - 0.05


def test_a_passage_clearance_that_cannot_fit_is_refused():
    with pytest.raises(ScenarioError, match="passage_clearance"):
        expand(_corridor(passage_clearance=2.5))
