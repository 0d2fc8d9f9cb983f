"""Analytic distances and contact rules on known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from comms import obstacle_geometry
from world.collisions import ObstacleGeometry, check_contacts
from world.scenarios import Motion, Obstacle

D = 0.15


def test_sphere_distance():
    d = obstacle_geometry.sphere_sdf(np.array([[2.0, 0, 0], [0, 0, 0]]), np.zeros(3), 1.0)
    np.testing.assert_allclose(d, [1.0, -1.0])


def test_capped_cylinder_distance_side_cap_rim_inside():
    pts = np.array([[2.0, 0, 0], [0, 0, 3.0], [2.0, 0, 3.0], [0.5, 0, 0], [0, 0, 1.9]])
    d = obstacle_geometry.cylinder_sdf(pts, np.zeros(3), np.array([0, 0, 1.0]), 1.0, 2.0)
    np.testing.assert_allclose(d, [1.0, 1.0, np.sqrt(2.0), -0.5, -0.1])
    # Tilted axis: the same geometry rotated.
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    d = obstacle_geometry.cylinder_sdf(np.array([axis * 3.0]), np.zeros(3), axis, 1.0, 2.0)
    np.testing.assert_allclose(d, [1.0])


def test_box_distance_face_edge_corner_inside():
    pts = np.array([[2.0, 0, 0], [2.0, 2.0, 0], [2.0, 2.0, 2.0], [0.5, 0, 0]])
    d = obstacle_geometry.box_sdf(pts, np.zeros(3), np.ones(3))
    np.testing.assert_allclose(d, [1.0, np.sqrt(2), np.sqrt(3), -0.5])


def _obstacles():
    return [
        Obstacle("sphere", (0.0, 0.0, 0.0), radius=1.0),
        Obstacle("cylinder", (10.0, 0.0, 0.0), radius=0.5, half_length=2.0, axis=(0.0, 0.0, 1.0)),
        Obstacle("box", (0.0, 10.0, 0.0), half_size=(1.0, 1.0, 1.0)),
    ]


def test_grouped_distances_equal_per_obstacle_sdf():
    obs = _obstacles() + [
        Obstacle("cylinder", (1.0, 2.0, 3.0), radius=0.3, half_length=1.0, axis=(0.6, 0.0, 0.8))
    ]
    geom = ObstacleGeometry.from_obstacles(obs)
    pts = np.random.default_rng(0).uniform(-5, 12, size=(200, 3))
    centers = np.array([ob.position(0.0) for ob in obs])
    expected = np.stack([ob.sdf(pts) for ob in obs], axis=1)
    np.testing.assert_allclose(geom.distances(pts, centers), expected, atol=1e-12)


@pytest.mark.parametrize(
    "position, contact, breach",
    [
        ([1.0 + 0.14, 0, 0], True, True),  # 0.14 from the sphere: closer than d
        ([1.0 + 0.2, 0, 0], False, True),  # between d and 2d: margin breach only
        ([1.0 + 0.31, 0, 0], False, False),
        ([10.0 + 0.5 + 0.1, 0, 0], True, True),  # cylinder side
        ([10.0, 0, 2.0 + 0.25], False, True),  # cylinder cap
        ([0.0, 10.0 + 1.0 + 0.05, 0], True, True),  # box face
    ],
)
def test_obstacle_contact_and_breach(position, contact, breach):
    obs = _obstacles()
    geom = ObstacleGeometry.from_obstacles(obs)
    centers = np.array([ob.position(0.0) for ob in obs])
    rep = check_contacts(np.array([position]), D, geom, centers)
    assert bool(rep.obstacle_contacts) == contact
    assert bool(rep.breaches) == breach


def test_agent_contacts_and_min_distances():
    geom = ObstacleGeometry.from_obstacles(_obstacles())
    centers = np.array([ob.position(0.0) for ob in _obstacles()])
    # Agents 0 and 1 are 0.29 apart (< 2d = 0.30); agent 2 is 0.31 from agent 0: no contact.
    pos = np.array([[5.0, 5.0, 0.0], [5.29, 5.0, 0.0], [5.0, 5.31, 0.0], [20.0, 20.0, 20.0]])
    rep = check_contacts(pos, D, geom, centers)
    assert rep.agent_contacts == [(0, 1)]
    np.testing.assert_allclose(rep.min_agent_distance[:3], [0.29, 0.29, 0.31])
    # Nearest obstacle of agent 0: the box's edge at (1, 9, 0), sqrt(4^2 + 4^2) away.
    np.testing.assert_allclose(rep.min_obstacle_distance[0], np.sqrt(32.0))
    # An absent agent takes part in nothing.
    rep = check_contacts(pos, D, geom, centers, present=np.array([True, False, True, True]))
    assert rep.agent_contacts == [] and np.isinf(rep.min_obstacle_distance[1])


def test_moving_obstacle_uses_current_pose():
    ob = Obstacle("sphere", (0.0, 0.0, 0.0), radius=0.5, motion=Motion("trefoil", speed=2.0))
    geom = ObstacleGeometry.from_obstacles([ob])
    for t in (0.0, 0.7, 1.9):
        here = ob.position(t)
        rep = check_contacts(here[None] + [0.5 + 0.1, 0, 0], D, geom, here[None])
        assert rep.obstacle_contacts == [(0, 0)]
        np.testing.assert_allclose(rep.min_obstacle_distance, [0.1])


def test_no_obstacles_no_agents_nearby():
    geom = ObstacleGeometry.from_obstacles([])
    rep = check_contacts(np.zeros((1, 3)), D, geom, np.zeros((0, 3)))
    assert np.isinf(rep.min_obstacle_distance[0]) and np.isinf(rep.min_agent_distance[0])
