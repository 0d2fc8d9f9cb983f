"""LiDAR: known obstacles at the right distance, other drones seen, own body excluded, the one-call
mj_multiRay scan on the ray scene equal to the per-ray mj_ray loop on the world's own model (long
geoms cut into pieces, drones far from where the scene was built, several threads, Crazyflie mode)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from world_test_helpers import SCENARIO_DIR, make_world

from world.collisions import ObstacleGeometry
from world.lidar import fibonacci_directions, geom_pieces, scan_multiray, scan_python_loop
from world.scenarios import expand, load_scenario
from world.sim import World


def test_fibonacci_pattern_is_unit_and_spread():
    dirs = fibonacci_directions(1504)
    assert dirs.shape == (1504, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.linalg.norm(dirs.mean(axis=0)) < 1e-2  # no bias towards any side
    # Every direction on the sphere has a ray within ~0.1 rad.
    probe = np.random.default_rng(0).normal(size=(2000, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    assert np.arccos(np.clip(probe @ dirs.T, -1, 1)).min(axis=1).max() < 0.1


def test_sees_a_known_sphere_at_the_right_distance():
    w = make_world(
        [([0, 0, 0], [0, 0, 5])], obstacles=[{"shape": "sphere", "center": [2.0, 0, 0], "radius": 0.5}]
    )
    pts = w.scan(0)
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 3
    assert len(pts) > 0
    dist = np.linalg.norm(pts, axis=1)
    assert abs(dist.min() - 1.5) < 0.02  # the sphere's near side
    np.testing.assert_allclose(
        np.linalg.norm(pts - [2.0, 0, 0], axis=1), 0.5, atol=1e-5
    )  # all on its surface


def test_range_limit_and_cap():
    far = make_world(
        [([0, 0, 0], [0, 0, 5])], obstacles=[{"shape": "sphere", "center": [4.6, 0, 0], "radius": 0.5}]
    )
    assert len(far.scan(0)) == 0  # the surface is 4.1 m away: out of range
    # Inside a closed box every ray hits; the scan keeps the nearest max_points.
    boxed = make_world(
        [([0, 0, 0], [0, 0, 5])],
        obstacles=[
            {"shape": "box", "center": [0, 0, 2.0], "half_size": [3, 3, 0.05]},
            {"shape": "box", "center": [0, 0, -2.0], "half_size": [3, 3, 0.05]},
            {"shape": "box", "center": [2.0, 0, 0], "half_size": [0.05, 3, 3]},
            {"shape": "box", "center": [-2.0, 0, 0], "half_size": [0.05, 3, 3]},
            {"shape": "box", "center": [0, 2.0, 0], "half_size": [3, 0.05, 3]},
            {"shape": "box", "center": [0, -2.0, 0], "half_size": [3, 0.05, 3]},
        ],
        sensing={"range": 4.0, "rate_hz": 15, "max_points": 1000},
    )
    pts = boxed.scan(0)
    assert len(pts) == 1000
    d = np.linalg.norm(pts, axis=1)
    assert d.max() <= 1.95 * np.sqrt(3) + 1e-6
    # The dropped ones are the farthest: everything kept is nearer than the 1000th nearest of all rays.
    assert d.max() < 3.0


def test_sees_another_drone_and_never_itself():
    w = make_world([([0, 0, 0], [0, 0, 5]), ([1.5, 0, 0], [1.5, 0, 5])])
    pts = w.scan(0)
    assert len(pts) > 0
    # Every hit is on the other drone's hull (radius d around its centre), none on drone 0's own.
    np.testing.assert_allclose(np.linalg.norm(pts - [1.5, 0, 0], axis=1), 0.15, atol=1e-5)
    assert np.linalg.norm(pts, axis=1).min() > 1.3
    alone = make_world([([0, 0, 0], [0, 0, 5])])
    assert len(alone.scan(0)) == 0  # its own body is excluded


def test_collided_drone_leaves_the_scans():
    w = make_world([([0, 0, 0], [0, 0, 5]), ([1.5, 0, 0], [1.5, 0, 5]), ([1.5, 1.0, 0], [1.5, 1.0, 5])])
    w.commit(2, 0.0, np.tile([1.5, 0.1, 0.0], (10, 1)), 1.0)  # a (perfectly tracked) jump onto drone 1
    w.advance()
    assert w.status(1).value == "collided" and w.status(2).value == "collided"
    assert len(w.scan(0)) == 0 and len(w.scan(1)) == 0


def test_scan_follows_moving_obstacle():
    obstacle = {
        "shape": "sphere",
        "center": [2.0, 0, 0],
        "radius": 0.4,
        "motion": {"kind": "trefoil", "speed": 2.0, "width": 1.0, "phase": 0.0},
    }
    w = make_world([([0, 0, 0], [0, 0, 5])], obstacles=[obstacle])
    for _ in range(7):
        w.advance()
    center = w.expanded.obstacles[0].position(w.t)
    pts = w.scan(0)
    np.testing.assert_allclose(np.linalg.norm(pts - center, axis=1), 0.4, atol=1e-5)


@pytest.mark.parametrize("name", ["default", "corridor-d10-n8"])
def test_multiray_equals_python_loop(name):
    w = World(expand(load_scenario(SCENARIO_DIR / f"{name}.yaml"), n_agents=6))
    # Put drones in the thick of it, tilted, so that the pattern rotation is exercised too.
    rng = np.random.default_rng(1)
    lift = np.array([0.0, 0.0, 2.0 if name != "default" else 0.0])
    _place(w, _free_positions(w, w.n_agents, rng, offset=lift), rng)
    assert _assert_scene_equals_loop(w) > 0
    # The free functions agree too, with a cap that truncates.
    body = int(w.index.drone_body[0])
    dirs = w.lidar.world_directions(w.data, body)
    a = scan_multiray(w.model, w.data, w.data.xpos[body], dirs, body, 4.0, 50)
    b = scan_python_loop(w.model, w.data, w.data.xpos[body], dirs, body, 4.0, 50)
    np.testing.assert_array_equal(a, b)


def _place(w: World, positions, rng: np.random.Generator | None = None) -> None:
    """Put drone i at positions[i] (tilted at random when rng is given) and recompute the poses."""
    for i, p in enumerate(positions):
        mocap = w.index.drone_mocap[i]
        w.data.mocap_pos[mocap] = p
        if rng is not None:
            q = rng.normal(size=4)
            w.data.mocap_quat[mocap] = q / np.linalg.norm(q)
    mujoco.mj_kinematics(w.model, w.data)


def _free_positions(
    w: World, n: int, rng: np.random.Generator, span: float = 3.0, offset: np.ndarray | None = None
) -> np.ndarray:
    """n random points in the cube of half-side `span` around `offset` (default the origin), at least
    2d from every obstacle: from inside an obstacle (a collided drone, which has no scan) the pieces'
    inner caps would be hit."""
    geometry = ObstacleGeometry.from_obstacles(w.expanded.obstacles)
    out = []
    while len(out) < n:
        p = rng.uniform(-span, span, 3) + (0.0 if offset is None else offset)
        if geometry.n == 0 or geometry.distances(p, w.obstacle_centers()).min() > 2 * w.radius:
            out.append(p)
    return np.array(out)


def _assert_scene_equals_loop(w: World) -> int:
    total = 0
    for i in range(w.n_agents):
        body = int(w.index.drone_body[i])
        fast, slow = w.lidar.scan(w.data, body), w.lidar.scan_loop(w.data, body)
        assert fast.shape == slow.shape
        np.testing.assert_allclose(fast, slow, atol=1e-6)
        total += len(fast)
    return total


def test_pieces_tile_long_geoms():
    cyl = geom_pieces(int(mujoco.mjtGeom.mjGEOM_CYLINDER), np.array([0.3, 9.0, 0.0]), 3.0)
    assert len(cyl) == 3
    np.testing.assert_allclose(sorted(off[2] for off, _ in cyl), [-6.0, 0.0, 6.0])
    assert all(size[1] == 3.0 and size[0] == 0.3 for _, size in cyl)
    box = geom_pieces(int(mujoco.mjtGeom.mjGEOM_BOX), np.array([7.0, 0.05, 2.0]), 3.0)
    assert len(box) == 3  # cut along x only
    np.testing.assert_allclose(sum(np.prod(2 * size) for _, size in box), 2 * 7.0 * 2 * 0.05 * 2 * 2.0)
    (whole,) = geom_pieces(int(mujoco.mjtGeom.mjGEOM_SPHERE), np.array([5.0, 0, 0]), 3.0)
    np.testing.assert_array_equal(whole[0], 0.0)


def test_cut_geoms_scan_as_whole_ones():
    # A tilted 16 m pillar, a 14 m x 6 m wall and a sphere around two drones: the scene's pieces
    # must give exactly the world model's hits.
    obstacles = [
        {
            "shape": "cylinder",
            "center": [0, 2.0, 0],
            "radius": 0.3,
            "half_length": 8.0,
            "axis": [1, 0.3, 0.2],
        },
        {"shape": "box", "center": [0, -2.5, 0], "half_size": [7.0, 0.05, 3.0]},
        {"shape": "sphere", "center": [2.5, 0, 0.5], "radius": 0.6},
    ]
    w = make_world([([0, 0, 0], [0, 0, 5]), ([-1, 0.5, 0], [-1, 0.5, 5])], obstacles=obstacles)
    assert w.lidar.scene.n_pieces > len(obstacles) + w.n_agents  # the long ones were cut
    assert _assert_scene_equals_loop(w) > 500
    _place(w, [[1.0, 0.3, -0.5], [-3.0, 0.0, 1.0]], np.random.default_rng(3))
    assert _assert_scene_equals_loop(w) > 500


def test_drones_far_from_where_the_scene_was_built_still_see_each_other():
    # The scene's world-body bound is fixed at compile time; the drones fly 500 m away from it.
    w = make_world([([0, 0, 0], [0, 0, 5]), ([1.0, 0, 0], [1.0, 0, 5])])
    _place(w, [[500.0, 0, 0], [501.5, 0, 0]])
    pts = w.scan(0)
    assert len(pts) > 0
    np.testing.assert_allclose(np.linalg.norm(pts - [1.5, 0, 0], axis=1), 0.15, atol=1e-5)
    _assert_scene_equals_loop(w)


def test_threaded_round_equals_one_scan_at_a_time():
    w = World(expand(load_scenario(SCENARIO_DIR / "default.yaml"), n_agents=12))
    _place(w, _free_positions(w, 12, np.random.default_rng(2), span=4.0), np.random.default_rng(4))
    bodies = [int(b) for b in w.index.drone_body]
    one = [w.lidar.scan(w.data, b) for b in bodies]
    for threads in (2, 3):
        for _ in range(3):  # the threads share the scene, never a scratch data
            many = w.lidar.scan_many(w.data, bodies, threads=threads)
            assert all(np.array_equal(a, b) for a, b in zip(one, many, strict=True))
    assert sum(map(len, one)) > 0


def test_scans_one_at_a_time_as_cast_are_the_rounds_scans(monkeypatch):
    """scan_each (what the world node sends from): every drone once, the very points of a round, one
    thread or several; and a worker's error is raised, not a hang or a missing scan."""
    w = World(expand(load_scenario(SCENARIO_DIR / "default.yaml"), n_agents=10))
    _place(w, _free_positions(w, 10, np.random.default_rng(3), span=4.0), np.random.default_rng(5))
    bodies = [int(b) for b in w.index.drone_body]
    one = [w.lidar.scan(w.data, b) for b in bodies]
    for threads in (1, 2, 3):
        each = list(w.lidar.scan_each(w.data, bodies, threads=threads))
        assert sorted(j for j, _ in each) == list(range(len(bodies)))
        assert all(np.array_equal(points, one[j]) for j, points in each)
    agents = w.flying()
    assert [i for i, _ in w.scans_each(agents)] != [] and list(w.scans(agents)) == agents
    real = w.lidar._scan_synced

    def failing(scratch, data, body_id):
        if body_id == bodies[4]:
            raise RuntimeError("ray cast failed")
        return real(scratch, data, body_id)

    monkeypatch.setattr(w.lidar, "_scan_synced", failing)
    with pytest.raises(RuntimeError, match="ray cast failed"):
        list(w.lidar.scan_each(w.data, bodies, threads=2))


def test_crazyflie_mode_scans_equal_the_loop():
    w = World(expand(load_scenario(SCENARIO_DIR / "forest-d10-n8-crazyflie.yaml"), n_agents=4))
    rng = np.random.default_rng(5)
    for i, p in enumerate(_free_positions(w, w.n_agents, rng)):
        q = w.index.drone_qpos[i]
        w.data.qpos[q : q + 3] = p
        quat = rng.normal(size=4)
        w.data.qpos[q + 3 : q + 7] = quat / np.linalg.norm(quat)
    mujoco.mj_kinematics(w.model, w.data)
    assert _assert_scene_equals_loop(w) > 0
