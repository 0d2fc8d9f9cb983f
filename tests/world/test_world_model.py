"""The Crazyflie MJCF and the one-model build: loading, actuators, the geom index."""

from __future__ import annotations

import mujoco
import numpy as np
from world_test_helpers import SCENARIO_DIR

from world import crazyflie
from world.model import OWNER_DRONE, OWNER_OBSTACLE, build_model
from world.scenarios import expand, load_scenario


def test_crazyflie_loads_with_menagerie_figures():
    model = crazyflie.crazyflie_spec().compile()
    body = model.body(crazyflie.BODY_NAME)
    assert abs(body.mass[0] - 0.027) < 1e-12
    np.testing.assert_allclose(model.body_inertia[body.id], [2.3951e-5, 2.3951e-5, 3.2347e-5])
    assert [model.actuator(i).name for i in range(model.nu)] == list(crazyflie.ACTUATORS)
    np.testing.assert_allclose(model.actuator_ctrlrange[0], [0.0, 0.35])
    np.testing.assert_allclose(model.actuator_gear[1, :6], [0, 0, 0, -1e-5, 0, 0])
    assert model.nq == 7 and model.nsensor == 3


def test_crazyflie_hovers_at_hover_thrust_and_climbs_above_it():
    model = crazyflie.crazyflie_spec().compile()
    data = mujoco.MjData(model)
    data.qpos[2] = 1.0
    data.ctrl[0] = crazyflie.HOVER_THRUST
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert abs(data.qpos[2] - 1.0) < 1e-6
    data.ctrl[0] = 0.35
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert data.qpos[2] > 1.5


def _expanded(name: str, n: int | None = None):
    return expand(load_scenario(SCENARIO_DIR / f"{name}.yaml"), n_agents=n)


def test_kinematic_model_index():
    ex = _expanded("default", 6)
    model, idx = build_model(ex)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    assert np.all(idx.drone_mocap >= 0) and np.all(idx.drone_qpos == -1)
    np.testing.assert_allclose(data.xpos[idx.drone_body], ex.starts)
    for i, geoms in enumerate(idx.drone_geoms):
        assert np.all(model.geom_bodyid[geoms] == idx.drone_body[i])  # one body: bodyexclude covers all
        assert all(idx.owner(int(g)) == ("agent", i) for g in geoms)
        assert idx.drone_hull_geom[i] in geoms
        assert abs(model.geom_size[idx.drone_hull_geom[i], 0] - ex.scenario.limits.radius) < 1e-12
    for k, ob in enumerate(ex.obstacles):
        g = int(idx.obstacle_geom[k])
        assert idx.owner(g) == ("obstacle", k)
        np.testing.assert_allclose(data.geom_xpos[g], ob.position(0.0), atol=1e-9)
        assert (idx.obstacle_mocap[k] >= 0) == ob.is_dynamic
    assert np.count_nonzero(idx.geom_owner_kind == OWNER_OBSTACLE) == len(ex.obstacles)
    assert np.count_nonzero(idx.geom_owner_kind == OWNER_DRONE) == sum(len(g) for g in idx.drone_geoms)
    assert idx.owner(-1) is None


def test_crazyflie_model_has_free_joints_and_actuators():
    ex = _expanded("forest-d10-n8-crazyflie", 4)
    model, idx = build_model(ex)
    assert model.nq == 7 * 4 and model.nu == 4 * 4
    assert np.all(idx.drone_mocap == -1)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.qpos[idx.drone_qpos[:, None] + np.arange(3)], ex.starts)
    names = [model.actuator(int(a)).name for a in idx.drone_actuators[2]]
    assert names == [f"drone2/{a}" for a in crazyflie.ACTUATORS]
    # The model steps (a controller comes later): hover thrust on every drone keeps them up.
    data.ctrl[idx.drone_actuators[:, 0]] = crazyflie.HOVER_THRUST
    for _ in range(100):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[idx.drone_qpos[:, None] + np.arange(3)], ex.starts, atol=1e-6)


def test_cylinder_orientation_follows_axis():
    ex = _expanded("corridor-d10-n8")
    model, idx = build_model(ex)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for k, ob in enumerate(ex.obstacles):
        if ob.shape == "cylinder":
            z_axis = data.geom_xmat[idx.obstacle_geom[k]].reshape(3, 3)[:, 2]
            np.testing.assert_allclose(np.abs(z_axis @ np.asarray(ob.axis)), 1.0, atol=1e-9)
