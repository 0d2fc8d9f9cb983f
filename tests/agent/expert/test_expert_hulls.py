"""Separating planes (LP and axis test), grown obstacle hulls, and trajectories' interval hulls."""

import numpy as np
import pytest
from expert_test_helpers import in_hull, obstacles_msg

from agent.expert.hulls import (
    HullSet,
    axis_planes,
    obstacle_hulls,
    segment_planes,
    separating_plane,
    trajectory_interval_vertices,
)
from comms.obstacle_geometry import trefoil_offset
from comms.trajectory import BSpline

CUBE = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)


def test_lp_finds_a_plane_between_separable_hulls():
    other = CUBE + [3.0, 0.0, 0.0]
    plane = separating_plane(CUBE, other)
    assert plane is not None
    assert np.all(CUBE @ plane.normal <= plane.bound + 1e-9)
    assert np.all(other @ plane.normal >= plane.bound - 1e-9)
    # The widest slab between two unit cubes 2 m apart along x is the plane x = 2 (the normal is x).
    np.testing.assert_allclose(plane.normal, [1, 0, 0], atol=1e-6)
    assert plane.gap == pytest.approx(2.0, abs=1e-6)


def test_lp_margin_moves_the_plane_and_reports_the_remaining_gap():
    other = CUBE + [3.0, 0.0, 0.0]
    plane = separating_plane(CUBE, other, margin=0.5)
    assert plane.gap == pytest.approx(1.5, abs=1e-6)
    assert plane.bound == pytest.approx(2.5, abs=1e-6)
    # Closer than the margin: still separable (a plane), but the gap is negative.
    tight = separating_plane(CUBE, other, margin=2.5)
    assert tight is not None and tight.gap == pytest.approx(-0.5, abs=1e-6)


def test_lp_says_overlapping_hulls_are_not_separable():
    assert separating_plane(CUBE, CUBE + 0.5) is None
    # A point inside the other hull.
    assert separating_plane(CUBE, np.array([[0.5, 0.5, 0.5]])) is None
    # Touching hulls are not separable with a positive slab either.
    assert separating_plane(CUBE, CUBE + [1.0, 0.0, 0.0]) is None


def test_lp_separates_a_diagonal_pair_that_the_axes_do_not():
    # Two thin rods crossing diagonally in projection: no axis-aligned plane separates them.
    a = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.2], [0.0, 1.0, 0.2]])
    plane = separating_plane(a, b)
    assert plane is not None and plane.gap > 0.19
    np.testing.assert_allclose(np.abs(plane.normal), [0, 0, 1], atol=1e-6)


def test_axis_planes_prove_separation_with_the_radius():
    own = CUBE[None, :4]  # a face-like set of 4 points
    pts = np.array([[[3.0, 0.5, 0.5]]])
    planes = axis_planes(own, pts, np.array([1.0]), np.array([False]))
    assert planes.gap[0] > 0.9  # the point is 3 m away, minus radius 1
    planes = axis_planes(own, pts, np.array([3.5]), np.array([False]))
    assert planes.gap[0] < 0.0


def test_segment_planes_fall_back_to_the_lp_and_agree_on_separability():
    rng = np.random.default_rng(3)
    for _ in range(20):
        own = rng.normal(size=(1, 4, 3)) * 0.3
        pts = rng.normal(size=(1, 1, 5, 3)) * 0.3 + rng.normal(size=3) * 1.2
        hulls = HullSet(pts, np.array([[0.05]]), np.array([False]), ("x",))
        normal, bound, gap, _ = segment_planes(own, hulls)
        lp = separating_plane(own[0], pts[0, 0], 0.05)
        if gap[0, 0] >= 0:
            assert np.all(own[0] @ normal[0, 0] <= bound[0, 0] + 1e-9)
            assert np.all(pts[0, 0] @ normal[0, 0] - 0.05 >= bound[0, 0] - 1e-9)
        if lp is not None and lp.gap >= 0:
            assert gap[0, 0] >= 0.0  # whatever the LP proves apart, segment_planes proves too


def test_static_obstacle_hulls_cover_the_grown_shapes():
    msg = obstacles_msg(
        [
            {"shape": "sphere", "center": [1, 2, 3], "radius": 0.4},
            {"shape": "cylinder", "center": [0, 0, 0], "radius": 0.3, "half_length": 2.0},
            {"shape": "box", "center": [5, 0, 0], "half_size": [0.5, 1.0, 1.5]},
        ]
    )
    times = np.linspace(0.0, 1.0, 8)
    hulls = obstacle_hulls(msg, times, margin=0.3)
    assert hulls.points.shape[:2] == (3, 7)
    np.testing.assert_allclose(hulls.radius[:, 0], [0.7, 0.6, 0.3])
    np.testing.assert_allclose(hulls.points[0, 0], np.tile([1, 2, 3], (hulls.points.shape[2], 1)))
    assert {tuple(p) for p in hulls.points[1, 0]} == {(0, 0, -2.0), (0, 0, 2.0)}
    assert hulls.aabb.tolist() == [False, False, True]
    np.testing.assert_allclose(hulls.points[2, 0].min(axis=0), [4.5, -1, -1.5])


def test_moving_obstacle_hull_contains_its_swept_path():
    width, speed, phase = 1.0, 2.0, 0.3
    msg = obstacles_msg(
        [
            {
                "shape": "sphere",
                "center": [0, 0, 0],
                "radius": 0.4,
                "motion": {"width": width, "speed": speed, "phase": phase},
            }
        ]
    )
    times = 0.5 + np.linspace(0.0, 1.0, 8)
    hulls = obstacle_hulls(msg, times, margin=0.0, samples=3)
    for s in range(7):
        t = np.linspace(times[s], times[s + 1], 101)
        path = trefoil_offset(width, speed, phase, t)  # the centre's true positions
        samples = hulls.points[0, s]
        # Every true centre is within the growth (radius - 0.4) of the sampled centres' polyline.
        seg_a, seg_b = samples[:-1], samples[1:]
        d = []
        for p in path:
            ab = seg_b - seg_a
            u = np.clip(
                np.einsum("ij,ij->i", p - seg_a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1
            )
            d.append(np.min(np.linalg.norm(seg_a + u[:, None] * ab - p, axis=1)))
        assert max(d) <= hulls.radius[0, s] - 0.4 + 1e-9


def test_interval_vertices_contain_the_trajectory_flown_in_the_interval():
    rng = np.random.default_rng(0)
    spline = BSpline(1.0)
    cp = np.cumsum(rng.normal(size=(10, 3)) * 0.4, axis=0)
    t0 = 0.23  # not aligned with the own segments
    times = 0.3 + np.linspace(0.0, 1.0, 8)  # the own intervals; the last ones run past the end
    verts = trajectory_interval_vertices(spline, cp, t0, times)
    for s, v in enumerate(verts):
        tau = np.linspace(times[s], times[s + 1], 25) - t0
        p = spline.evaluate(cp, np.clip(tau, 0.0, 1.0))
        assert in_hull(p, v, tol=1e-7).all(), f"interval {s}"
    # Entirely past the end: only the end point (held there).
    late = trajectory_interval_vertices(spline, cp, t0, np.array([2.0, 2.1]))
    np.testing.assert_allclose(late[0], cp[-1][None])
