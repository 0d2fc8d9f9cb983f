"""Definition 1's safe set: exact point-to-simplex distances (against ProxQP's projection onto the
simplex), the shrinking margin, the own-hull exclusion, and the KD-tree path equal to brute force."""

from __future__ import annotations

import numpy as np
import proxsuite
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.policy.safe_set import (
    SafeSetLabeller,
    cloud_without_self,
    joint_cloud,
    point_tetrahedron_distance,
    point_triangle_distance,
    sample_trajectories,
)
from agent.projection import Limits, Projector
from comms.trajectory import BSpline

SPLINE = BSpline(1.0)


def simplex_distance(point: np.ndarray, vertices: np.ndarray) -> float:
    """min ||V^T l - p|| over the simplex l >= 0, sum l = 1: a QP solved by ProxQP."""
    n = len(vertices)
    h = vertices @ vertices.T + 1e-12 * np.eye(n)
    g = -vertices @ point
    res = proxsuite.proxqp.dense.solve(
        h, g, np.ones((1, n)), np.ones(1), np.eye(n), np.zeros(n), np.full(n, 1e20), eps_abs=1e-12
    )
    return float(np.linalg.norm(vertices.T @ res.x - point))


def random_simplices(rng: np.random.Generator, count: int, n_vertices: int) -> np.ndarray:
    out = rng.normal(size=(count, n_vertices, 3))
    out[0, 1] = out[0, 0]  # a repeated vertex
    out[1] = out[1, 0]  # a point
    out[2, 2] = 0.5 * (out[2, 0] + out[2, 1])  # collinear
    if n_vertices == 4:
        out[3, 3] = out[3, 0] + 0.3 * (out[3, 1] - out[3, 0]) + 0.7 * (out[3, 2] - out[3, 0])  # flat
    return out


@pytest.mark.parametrize("n_vertices", [3, 4])
def test_distances_equal_the_qp_projection(n_vertices):
    rng = np.random.default_rng(n_vertices)
    simplices = random_simplices(rng, 12, n_vertices)
    points = rng.normal(scale=1.5, size=(40, 3))
    if n_vertices == 3:
        dist = point_triangle_distance(points, simplices)
    else:
        dist = point_tetrahedron_distance(points, simplices)
    for p, point in enumerate(points):
        for t, simplex in enumerate(simplices):
            assert dist[p, t] == pytest.approx(simplex_distance(point, simplex), abs=1e-6)


def test_points_inside_a_tetrahedron_are_at_distance_zero():
    tet = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=float)
    weights = np.random.default_rng(0).dirichlet(np.ones(4), size=50)
    np.testing.assert_array_equal(point_tetrahedron_distance(weights @ tet[0], tet), 0.0)
    np.testing.assert_allclose(point_tetrahedron_distance(np.array([[1.0, 1.0, 1.0]]), tet), 2 / np.sqrt(3))


def straight(start, velocity) -> np.ndarray:
    """Control points of p(t) = start + velocity t (Greville abscissae)."""
    knots = SPLINE.knots
    greville = np.array([knots[i + 1 : i + 4].mean() for i in range(SPLINE.n_control)])
    return np.asarray(start, float) + greville[:, None] * np.asarray(velocity, float)


def test_shrinking_margin_guards_the_start_more_than_the_end():
    labeller = SafeSetLabeller(SPLINE, margin_start=0.3)
    margins = labeller.segment_margins()
    assert margins[0] == 0.3 and np.all(np.diff(margins) < 0) and margins[-1] > 0
    cp = straight([0, 0, 0], [2, 0, 0])  # 2 m along x in 1 s
    near_start = np.array([[0.05, 0.2, 0.0]])  # 0.2 m off the start: inside the 0.3 m margin
    near_end = np.array([[1.95, 0.2, 0.0]])  # 0.2 m off the end: the margin there is 0.3 / 7
    assert not labeller.is_safe(cp[None], near_start)[0]
    assert labeller.is_safe(cp[None], near_end)[0]
    assert labeller.is_safe(cp[None], np.zeros((0, 3)))[0]
    on_path = np.array([[1.0, 0.0, 0.0]])
    assert not labeller.is_safe(cp[None], on_path)[0]
    assert labeller.violations(cp[None], on_path)[0].min() == pytest.approx(0.0, abs=1e-9)
    assert np.isinf(labeller.violations(cp[None], near_end)).all()


def test_a_hovering_drone_has_a_point_hull():
    labeller = SafeSetLabeller(SPLINE, margin_start=0.3)
    hover = np.tile([1.0, 2.0, 3.0], (SPLINE.n_control, 1))
    assert not labeller.is_safe(hover[None], np.array([[1.0, 2.0, 3.25]]))[0]
    assert labeller.is_safe(hover[None], np.array([[1.0, 2.0, 3.35]]))[0]


def test_joint_cloud_drops_the_drones_own_hull():
    positions = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    # Drone 1 sees drone 0's hull (0.15 m around the origin) and a wall point.
    scans = [np.array([[0.85, 0.0, 0.0]]), np.array([[-0.85, 0.0, 0.0], [2.0, 0.0, 0.0]])]
    cloud = joint_cloud(positions, scans)
    np.testing.assert_allclose(cloud, [[0.85, 0, 0], [0.15, 0, 0], [3.0, 0, 0]])
    mine = cloud_without_self(cloud, positions[0], 0.15)
    np.testing.assert_allclose(mine, [[0.85, 0, 0], [3.0, 0, 0]])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), spread=st.floats(0.2, 3.0))
def test_kd_tree_violations_equal_brute_force(seed, spread):
    rng = np.random.default_rng(seed)
    labeller = SafeSetLabeller(SPLINE, margin_start=0.3)
    cps = rng.normal(scale=spread, size=(3, SPLINE.n_control, 3)).cumsum(axis=1) * 0.3
    cloud = rng.uniform(-2 * spread, 2 * spread, size=(200, 3))
    hulls = labeller.hulls(cps)
    brute = np.stack([point_tetrahedron_distance(cloud, h).min(axis=0) for h in hulls])  # (B, S)
    margins = labeller.segment_margins()
    expected = np.where(brute <= margins, brute, np.inf)
    np.testing.assert_allclose(labeller.violations(cps, cloud), expected, atol=1e-12)
    np.testing.assert_array_equal(labeller.is_safe(cps, cloud), (brute > margins).all(axis=-1))


def test_bad_margins_are_refused():
    with pytest.raises(ValueError, match="margins"):
        SafeSetLabeller(SPLINE, margin_start=-0.1)


def test_random_trajectories_start_at_the_state_and_keep_the_limits():
    limits = Limits(v_max=[3.5, 3.5, 3.5], a_max=[20.0, 20.0, 9.6])
    projector = Projector(SPLINE, limits, warm_start=False)
    v0, a0 = np.array([1.0, -0.5, 0.2]), np.array([0.0, 2.0, -1.0])
    cps = sample_trajectories(projector, v0, a0, 60, np.random.default_rng(0))
    assert cps.shape == (60, SPLINE.n_control, 3)
    for cp in cps:
        p, v, a = (SPLINE.evaluate(cp, 0.0, d)[0] for d in range(3))
        np.testing.assert_allclose(p, 0.0, atol=1e-9)
        np.testing.assert_allclose(v, v0, atol=1e-6)
        np.testing.assert_allclose(a, a0, atol=1e-6)
        assert np.all(np.abs(SPLINE.minvo_vertices(cp, 1)) <= limits.v_max + 1e-3)
        assert np.all(np.abs(SPLINE.minvo_vertices(cp, 2)) <= limits.a_max + 1e-3)
    ends = cps[:, -1]
    lengths = np.linalg.norm(ends, axis=1)
    assert lengths.min() < 1.0 and lengths.max() > 2.5  # short and long ones
    assert np.linalg.norm((ends / lengths[:, None]).mean(axis=0)) < 0.5  # every direction
    # Repeatable per seed up to ProxQP's last bits (its results vary with heap alignment).
    again = sample_trajectories(projector, v0, a0, 60, np.random.default_rng(0))
    np.testing.assert_allclose(cps, again, rtol=0, atol=1e-12)
