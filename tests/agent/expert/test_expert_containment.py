"""The guarantee the separating planes rest on: every segment of a committed trajectory lies inside the
hull of its 4 MINVO position vertices, so planes that keep the vertices apart keep the drone apart."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from comms.trajectory import BSpline, minvo_basis


def barycentric(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(n, 4) affine coordinates of points (n, 3) in the tetrahedron of vertices (4, 3)."""
    a = np.vstack([vertices.T, np.ones((1, 4))])
    return np.linalg.solve(a, np.vstack([points.T, np.ones((1, len(points)))])).T


control_points = arrays(
    np.float64, (10, 3), elements=st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
)


@settings(max_examples=60, deadline=None)
@given(cp=control_points, horizon=st.sampled_from([0.5, 1.0, 3.0]))
def test_every_segment_lies_in_its_minvo_hull(cp, horizon):
    spline = BSpline(horizon)
    vertices = spline.minvo_vertices(cp)  # (7, 4, 3)
    dt = spline.segment_duration
    for s in range(spline.n_segments):
        t = s * dt + np.linspace(0.0, dt, 41)
        p = spline.evaluate(cp, t)  # the end belongs to the next segment, but positions are continuous
        v = vertices[s]
        # A degenerate tetrahedron (flat or collinear segment) has no affine coordinates: the
        # containment then follows from the basis being a non-negative partition of unity.
        with np.errstate(all="ignore"):
            det = np.linalg.det(np.vstack([v.T, np.ones((1, 4))]))
        if not abs(det) >= 1e-9:
            continue
        lam = barycentric(p, v)
        assert lam.min() >= -1e-7, f"segment {s}: {lam.min()}"


def test_the_minvo_basis_is_a_non_negative_partition_of_unity():
    # The reason the containment holds for every curve, degenerate ones included.
    u = np.linspace(0.0, 1.0, 1001)
    basis = minvo_basis(3) @ np.vstack([u**3, u**2, u, np.ones_like(u)])
    assert basis.min() >= -1e-12
    np.testing.assert_allclose(basis.sum(axis=0), 1.0, atol=1e-12)
