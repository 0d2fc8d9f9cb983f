"""Crazyflie mode: MuJoCo physics with the SE(3) controller on every drone (real MuJoCo, no mocks)."""

from __future__ import annotations

import numpy as np
import pytest

from comms.trajectory import BSpline
from world.controller import LeeController, LeeGains, MotorLimits
from world.scenarios import expand, parse_scenario
from world.sim import World
from world.tracking import FigureEight, crazyflie_scenario, fly_reference

HORIZON = 3.0


def _world(endpoints, **overrides) -> World:
    return World(expand(parse_scenario(crazyflie_scenario(endpoints, **overrides))))


def _rest_to_rest(start, end) -> np.ndarray:
    """Control points of a rest-to-rest move: three at the start, three at the end, linear between."""
    s = np.linspace(0.0, 1.0, 10)
    s[:3], s[-3:] = 0.0, 1.0
    return np.asarray(start, float) + s[:, None] * (np.asarray(end, float) - np.asarray(start, float))


def test_hover_holds_position_and_attitude():
    w = _world([([0, 0, 1], [5, 0, 1])])
    for _ in range(30):  # 2 s without any commit: hover at the start
        w.advance()
    s = w.state(0)
    np.testing.assert_allclose(s.position, [0, 0, 1], atol=1e-4)
    np.testing.assert_allclose(s.quaternion, [1, 0, 0, 0], atol=1e-4)
    assert np.linalg.norm(s.velocity) < 1e-3
    assert w.status(0).value == "flying"


def test_state_is_the_simulated_body():
    w = _world([([0, 0, 1], [5, 0, 1])])
    w.commit(0, 0.0, _rest_to_rest([0, 0, 1], [1, 0.5, 1.2]), HORIZON)
    for _ in range(10):
        w.advance()
    q, v = int(w.index.drone_qpos[0]), int(w.index.drone_qvel[0])
    s = w.state(0)
    np.testing.assert_array_equal(s.position, w.data.qpos[q : q + 3])
    np.testing.assert_allclose(s.quaternion, w.data.qpos[q + 3 : q + 7], atol=1e-12)
    np.testing.assert_array_equal(s.velocity, w.data.qvel[v : v + 3])
    np.testing.assert_allclose(w.data.xpos[w.index.drone_body[0]], s.position, atol=1e-12)
    assert s.quaternion[2] != 0.0  # moving along +x tilts it about +y: a real attitude, not the level start


def test_step_is_tracked_and_settles():
    """A 1 m rest-to-rest move in 3 s (peak 0.5 m/s, about 1.3 m/s^2): within 3 cm of the reference
    all along and within 5 mm of the end point 1 s after the move ends."""
    w = _world([([0, 0, 1], [5, 0, 1])])
    end = np.array([1.0, 0.0, 1.0])
    w.commit(0, 0.0, _rest_to_rest([0, 0, 1], end), HORIZON)
    for _ in range(60):  # 4 s
        w.advance()
    tr = w.tracking(0)
    assert tr["tracking_max_m"] < 0.03 and tr["tracking_rms_m"] < 0.015
    assert np.linalg.norm(w.state(0).position - end) < 5e-3
    assert tr["motor_saturation_share"] == 0.0


def test_figure_eight_is_tracked_within_two_centimetres():
    """The controller alone on an analytic figure-eight at Crazyswarm's 0.76 m/s mean speed, one loop."""
    fig = FigureEight(mean_speed=0.76)
    r = fly_reference(fig, fig.period)
    assert r["rms_m"] < 0.02 and r["max_m"] < 0.03
    assert r["saturated_share"] == 0.0


def test_mixer_keeps_every_rotor_within_its_limits():
    motors = MotorLimits()
    rng = np.random.default_rng(0)
    n = 2000
    thrust = rng.uniform(-0.2, 1.0, n)
    moments = rng.normal(size=(n, 3)) * motors.moment_max * 2
    forces, saturated = motors.mix(thrust, moments)
    assert forces.min() >= 0.0 and forces.max() <= motors.motor_thrust_max
    assert saturated.any()
    # What needs no clipping comes out exactly.
    small_t = np.full(5, 0.27)
    small_m = rng.normal(size=(5, 3)) * 1e-4
    f, sat = motors.mix(small_t, small_m)
    np.testing.assert_allclose(f @ motors.allocation.T, np.column_stack([small_t, small_m]), atol=1e-12)
    assert not sat.any()
    np.testing.assert_allclose(motors.moment_max, [7.806e-3, 7.806e-3, 1.4315e-3], rtol=1e-3)
    assert motors.thrust_max == pytest.approx(0.48)


def test_an_impossible_jump_saturates_but_respects_the_limits():
    """A commit whose every control point is 3 m away (an instant jump): the mixer saturates; the
    actuators never leave the rotors' limits, and the drone does not flip."""
    w = _world([([0, 0, 2], [9, 0, 2])])
    w.commit(0, 0.0, np.tile([3.0, 0.0, 2.0], (10, 1)), HORIZON)
    motors = MotorLimits()
    inv = np.linalg.inv(motors.allocation)
    acts = w.index.drone_actuators[0]
    for _ in range(45):
        w.advance()
        forces = inv @ w.data.ctrl[acts]
        assert forces.min() >= -1e-12 and forces.max() <= motors.motor_thrust_max + 1e-12
    assert w.tracking(0)["motor_saturation_share"] > 0.0
    assert w.status(0).value in ("flying", "reached")
    assert np.linalg.norm(w.state(0).position - [3.0, 0.0, 2.0]) < 0.3


def test_flipped_drone_is_recorded_as_collided():
    w = _world([([0, 0, 2], [5, 0, 2])])
    q = int(w.index.drone_qpos[0])
    w.data.qpos[q + 3 : q + 7] = [0.0, 1.0, 0.0, 0.0]  # upside down (180 degrees about x)
    events = w.advance()
    assert w.status(0).value == "collided"
    assert [(e.kind.value, e.partner) for e in events] == [("collision", "flip")]
    agent = w.result()["agents"][0]
    assert agent["collided"] and agent["collisions"][0]["with"] == "flip"
    stopped = w.state(0).position
    for _ in range(5):  # a wreck stays where it crashed
        w.advance()
    np.testing.assert_allclose(w.state(0).position, stopped, atol=1e-12)


def test_ground_hit_is_recorded():
    w = _world([([0, 0, 1], [5, 0, 1])], ground_z=0.0)
    w.commit(0, 0.0, _rest_to_rest([0, 0, 1], [0, 0, -1.0]), HORIZON)  # straight down through the ground
    for _ in range(45):
        w.advance()
        if w.status(0).value != "flying":
            break
    agent = w.result()["agents"][0]
    assert agent["status"] == "collided" and agent["collisions"][0]["with"] == "ground"
    assert 0.0 <= agent["collisions"][0]["distance"] < 0.1  # centre within d of the ground


def test_bad_controller_settings_are_refused():
    with pytest.raises(ValueError, match="kp"):
        LeeGains(kp=(7.0, -1.0, 7.0))
    with pytest.raises(ValueError, match="motor_thrust_max"):
        MotorLimits(motor_thrust_max=0.0)
    with pytest.raises(ValueError, match="mass"):
        LeeController(mass=0.0)


def test_two_drones_collide_from_their_simulated_positions():
    w = _world([([0, 0, 1], [5, 0, 1]), ([1, 0, 1], [-4, 0, 1])])
    w.commit(0, 0.0, _rest_to_rest([0, 0, 1], [1, 0, 1]), HORIZON)
    w.commit(1, 0.0, _rest_to_rest([1, 0, 1], [0, 0, 1]), HORIZON)
    for _ in range(30):
        w.advance()
    res = w.result()
    assert [a["collisions"][0]["with"] for a in res["agents"]] == ["agent:1", "agent:0"]
    d = res["agents"][0]["collisions"][0]["distance"]
    assert 0.15 < d < 0.2  # centres just inside 2d = 0.2 m: checked at every 2 ms physics step


def test_crazyflie_spline_end_state_helper_matches_world_reference():
    # The world holds the end point past a commit's end: flying past it leaves the drone at rest there.
    w = _world([([0, 0, 1], [5, 0, 1])])
    cp = _rest_to_rest([0, 0, 1], [0.5, 0, 1])
    w.commit(0, 0.0, cp, HORIZON)
    for _ in range(75):  # 5 s
        w.advance()
    np.testing.assert_allclose(w.state(0).position, BSpline(HORIZON).evaluate(cp, HORIZON)[0], atol=5e-3)
