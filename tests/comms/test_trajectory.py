"""MINVO basis against the published numbers, the B-spline against scipy, and the hull/bound properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.interpolate import BSpline as ScipyBSpline

from comms.trajectory import (
    BSpline,
    control_points_from_q,
    minvo_basis,
    monomials,
    q_from_control_points,
)

# Published MINVO bases on [0, 1] (Tordesillas & How 2022, as shipped in mit-acl/mader's
# mader_types.hpp, A_pos_mv_rest and A_vel_mv_rest), rows = basis polynomials, descending powers.
PUBLISHED_DEGREE_3 = np.array(
    [
        [
            -3.4416308968564117698463178385282,
            6.9895481477801393310755884158425,
            -4.4622887507045296828778191411402,
            0.91437149978080234369315348885721,
        ],
        [
            6.6792587327074839365081970754545,
            -11.845989901556746914934592496138,
            5.2523596690684613008670567069203,
            0.0,
        ],
        [
            -6.6792587327074839365081970754545,
            8.1917862965657040064115790301003,
            -1.5981560640774179482548333908198,
            0.085628500219197656306846511142794,
        ],
        [
            3.4416308968564117698463178385282,
            -3.3353445427890959784633650997421,
            0.80808514571348655231020075007109,
            0.0,
        ],
    ]
)
PUBLISHED_DEGREE_2 = np.array(
    [
        [
            1.4999999992328318931811281800037,
            -2.3660254034601951866889635311964,
            0.9330127021136816189983420599674,
        ],
        [-2.9999999984656637863622563600074, 2.9999999984656637863622563600074, 0.0],
        [
            1.4999999992328318931811281800037,
            -0.6339745950054685996732928288111,
            0.066987297886318325490506708774774,
        ],
    ]
)
# Bspline -> MINVO position for an interior segment of a uniform cubic B-spline (M_pos_bs2mv_rest).
PUBLISHED_BS2MV_REST = np.array(
    [
        [
            0.18372189915240555446729331379174,
            0.057009540927778309948870116841135,
            -0.015455155707597117986651369392348,
            -0.0053387944495218164764338553140988,
        ],
        [
            0.70176522577378919187651717948029,
            0.66657381254229419731416328431806,
            0.29187180223752384744528853843804,
            0.11985166952332582113172065874096,
        ],
        [
            0.11985166952332682033244282138185,
            0.29187180223752445806795208227413,
            0.66657381254229419731416328431806,
            0.70176522577378930289881964199594,
        ],
        [
            -0.0053387944495217444854096022766043,
            -0.015455155707597083292181849856206,
            0.057009540927778303009976212933907,
            0.18372189915240558222286892942066,
        ],
    ]
)


@pytest.mark.parametrize("degree, published", [(3, PUBLISHED_DEGREE_3), (2, PUBLISHED_DEGREE_2)])
def test_minvo_basis_matches_published_numbers(degree, published):
    np.testing.assert_allclose(minvo_basis(degree), published, atol=1e-6)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_minvo_basis_is_a_nonnegative_partition_of_unity(degree):
    values = monomials(np.linspace(0, 1, 2001), degree) @ minvo_basis(degree).T
    assert values.min() >= -1e-9
    np.testing.assert_allclose(values.sum(axis=1), 1.0, atol=1e-12)


def test_minvo_basis_rejects_other_degrees():
    with pytest.raises(ValueError, match="degrees 1, 2 and 3"):
        minvo_basis(4)


def test_interior_segment_conversion_matches_published_bspline_to_minvo():
    spline = BSpline(horizon=7.0)
    pos_map = spline.minvo_position_map()  # (7, 4, 10)
    # Segment 3 of a 10-point clamped spline is uniform (knots away from the clamped ends) and
    # depends on control points 3..6.
    segment = pos_map[3][:, 3:7]
    # Published rows index B-spline points and columns MINVO vertices: V = Q_bs @ M.
    np.testing.assert_allclose(segment.T, PUBLISHED_BS2MV_REST, atol=1e-6)


@pytest.mark.parametrize("horizon", [1.0, 3.0])
def test_evaluation_matches_scipy(horizon):
    spline = BSpline(horizon)
    rng = np.random.default_rng(1)
    cp = rng.normal(size=(10, 3))
    reference = ScipyBSpline(spline.knots, cp, 3)
    t = np.linspace(0, horizon, 257)
    np.testing.assert_allclose(spline.evaluate(cp, t), reference(t), atol=1e-10)
    for d in (1, 2, 3):
        np.testing.assert_allclose(spline.evaluate(cp, t, d), reference.derivative(d)(t), atol=1e-7 * 50**d)


def test_initial_condition_rows_give_state_at_zero():
    spline = BSpline(1.0)
    cp = np.random.default_rng(2).normal(size=(10, 3))
    rows = spline.initial_condition_rows()
    for d in range(3):
        np.testing.assert_allclose(rows[d] @ cp, spline.evaluate(cp, 0.0, d)[0], atol=1e-9)
    assert np.abs(rows[:, 3:]).max() < 1e-9, "p(0), v(0), a(0) depend only on the first three control points"


def test_q_layout_is_axis_major():
    cp = np.arange(30.0).reshape(10, 3)
    q = q_from_control_points(cp)
    assert q[0] == cp[0, 0] and q[10] == cp[0, 1] and q[29] == cp[9, 2]
    np.testing.assert_array_equal(control_points_from_q(q), cp)
    with pytest.raises(ValueError, match=r"\(10, 3\)"):
        q_from_control_points(np.zeros((3, 10)))


control_points = arrays(np.float64, (10, 3), elements=st.floats(-5, 5, allow_nan=False, width=64))


@settings(max_examples=60, deadline=None)
@given(cp=control_points, horizon=st.sampled_from([1.0, 3.0]))
def test_curve_lies_in_each_segments_minvo_hull(cp, horizon):
    # Support-function test (robust to flat hulls): along every direction d, no point of the
    # segment goes further than the furthest vertex.
    spline = BSpline(horizon)
    vertices = spline.minvo_vertices(cp)  # (7, 4, 3)
    directions = np.random.default_rng(0).normal(size=(64, 3))
    directions = np.vstack([directions, np.eye(3), -np.eye(3)])
    u = np.linspace(0, 1, 101)
    scale = 1e-9 * (1 + np.abs(cp).max())
    for s in range(spline.n_segments):
        points = spline.evaluate(cp, (s + u) * spline.segment_duration)
        along_curve = (points @ directions.T).max(axis=0)
        along_vertices = (vertices[s] @ directions.T).max(axis=0)
        assert np.all(along_curve <= along_vertices + scale * np.abs(directions).sum(axis=1))


@settings(max_examples=60, deadline=None)
@given(cp=control_points, horizon=st.sampled_from([1.0, 3.0]))
def test_minvo_velocity_and_acceleration_vertices_bound_the_sampled_curve(cp, horizon):
    spline = BSpline(horizon)
    t = np.linspace(0, horizon, 701)
    for derivative in (1, 2):
        vertices = spline.minvo_vertices(cp, derivative)  # (7, k, 3)
        samples = spline.evaluate(cp, t, derivative)
        bound = np.abs(vertices).reshape(-1, 3).max(axis=0)
        assert np.all(np.abs(samples) <= bound * (1 + 1e-9) + 1e-9)
        # Per segment, too: each segment's samples are within that segment's vertex box.
        seg = np.minimum((t / spline.segment_duration).astype(int), spline.n_segments - 1)
        for s in range(spline.n_segments):
            lo, hi = vertices[s].min(axis=0), vertices[s].max(axis=0)
            inside = samples[seg == s]
            assert np.all(inside >= lo - 1e-7) and np.all(inside <= hi + 1e-7)


def test_bad_horizon_is_rejected():
    with pytest.raises(ValueError, match="horizon"):
        BSpline(0.0)
