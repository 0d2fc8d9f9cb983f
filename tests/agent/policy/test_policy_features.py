"""Input features: units, frames, goal projection, bad points, empty scans, fixed size."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.config import default_config
from agent.policy.features import (
    build_observation,
    canonical_quaternion,
    present_inputs,
    quaternion_to_matrix,
    stack_observations,
)

CFG = default_config().replace(n_points=32)
IDENTITY = [1.0, 0.0, 0.0, 0.0]


def obs_of(points, velocity=(0, 0, 0), acceleration=(0, 0, 0), quaternion=IDENTITY, goal=(1, 0, 0), **kw):
    return build_observation(points, velocity, acceleration, quaternion, goal, CFG, **kw)


def test_units_and_layout() -> None:
    pts = np.array([[4.0, 0.0, 0.0], [0.0, -2.0, 1.0]])
    o = obs_of(pts, velocity=(3.5, -1.75, 0.0), acceleration=(10.0, 0.0, 9.6), goal=(0.0, 2.0, 0.0))
    assert o.points.shape == (32, 3) and o.points.dtype == torch.float32
    np.testing.assert_allclose(o.points[:2].numpy(), pts / 4.0)
    assert o.mask.tolist() == [True, True] + [False] * 30
    assert o.n_valid == 2
    np.testing.assert_allclose(o.state[0:3].numpy(), [0.0, 0.5, 0.0])  # goal / R
    np.testing.assert_allclose(o.state[3:6].numpy(), [1.0, -0.5, 0.0])  # velocity / v_max
    np.testing.assert_allclose(o.state[6:9].numpy(), [0.5, 0.0, 1.0])  # acceleration / a_max
    np.testing.assert_allclose(o.state[9:13].numpy(), IDENTITY)


def test_far_goal_is_projected_on_the_sensing_sphere() -> None:
    o = obs_of(np.zeros((0, 3)), goal=(30.0, 40.0, 0.0))  # 50 m away, R = 4
    goal = o.state[:3].numpy()
    np.testing.assert_allclose(np.linalg.norm(goal), 1.0, rtol=1e-6)
    np.testing.assert_allclose(goal, [0.6, 0.8, 0.0], rtol=1e-6)


def test_non_finite_points_are_dropped_and_counted() -> None:
    pts = np.array([[1.0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0], [0, 0, 2.0], [-np.inf, 1, 1]])
    o = obs_of(pts)
    assert o.n_dropped == 3 and o.n_valid == 2
    np.testing.assert_allclose(o.points[:2].numpy(), [[0.25, 0, 0], [0, 0, 0.5]])
    assert torch.isfinite(o.points).all()


def test_empty_scan_is_all_padding() -> None:
    for empty in (np.zeros((0, 3)), [], np.full((3, 3), np.nan)):
        o = obs_of(empty)
        assert o.n_valid == 0 and not o.mask.any()
        assert (o.points == 0).all()


def test_too_many_points_keeps_the_nearest() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100, 3)) * 3
    o = obs_of(pts)
    assert o.n_truncated == 68 and o.n_valid == 32
    dist = np.linalg.norm(pts, axis=1)
    kept = np.sort(np.linalg.norm(o.points.numpy() * 4.0, axis=1))
    np.testing.assert_allclose(kept, np.sort(dist)[:32], rtol=1e-5)


@pytest.mark.parametrize("n_points", [0, 5, 32, 100])
@pytest.mark.parametrize("frame", ["world", "body"])
def test_present_inputs_are_the_observations_present_slots_bit_for_bit(n_points: int, frame: str) -> None:
    rng = np.random.default_rng(n_points)
    pts = rng.normal(size=(n_points, 3)) * 3
    if n_points:
        pts[0, 1] = np.nan  # dropped by both
    args = (pts, rng.normal(size=3), rng.normal(size=3), rng.normal(size=4), rng.normal(size=3) * 9, CFG)
    o = build_observation(*args, points_frame=frame)
    p = present_inputs(*args, points_frame=frame)
    assert p.points.dtype == p.state.dtype == np.float32 and p.points.shape == (o.n_valid, 3)
    np.testing.assert_array_equal(p.points, o.points.numpy()[: o.n_valid])
    np.testing.assert_array_equal(p.state, o.state.numpy())
    assert (p.n_dropped, p.n_truncated) == (o.n_dropped, o.n_truncated)


def test_world_frame_points_are_not_rotated_body_frame_points_are() -> None:
    yaw90 = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # +90 deg about z
    pts = np.array([[2.0, 0.0, 0.0]])
    world = obs_of(pts, quaternion=yaw90)
    np.testing.assert_allclose(world.points[0].numpy(), [0.5, 0.0, 0.0], atol=1e-7)
    body = obs_of(pts, quaternion=yaw90, points_frame="body")
    # The body x axis points along world y after a +90 deg yaw.
    np.testing.assert_allclose(body.points[0].numpy(), [0.0, 0.5, 0.0], atol=1e-7)
    with pytest.raises(ValueError, match="points_frame"):
        obs_of(pts, points_frame="sensor")


def test_quaternion_is_normalised_and_sign_canonical() -> None:
    q = np.array([0.5, -0.5, 0.5, 0.5]) * 3.0
    np.testing.assert_allclose(canonical_quaternion(q), canonical_quaternion(-q))
    np.testing.assert_allclose(np.linalg.norm(canonical_quaternion(q)), 1.0)
    m = quaternion_to_matrix(q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="zero norm"):
        canonical_quaternion([0, 0, 0, 0])


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="scan_points"):
        obs_of(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="velocity"):
        obs_of(np.zeros((1, 3)), velocity=(np.nan, 0, 0))
    with pytest.raises(ValueError, match="goal_rel"):
        obs_of(np.zeros((1, 3)), goal=(1, 2))


def test_stack_observations_shapes() -> None:
    graphs = [[obs_of(np.ones((i + 1, 3))) for i in range(3)] for _ in range(2)]
    points, mask, state = stack_observations(graphs)
    assert points.shape == (2, 3, 32, 3) and mask.shape == (2, 3, 32) and state.shape == (2, 3, 13)
    assert mask.sum(-1).tolist() == [[1, 2, 3], [1, 2, 3]]
    with pytest.raises(ValueError, match="same number of drones"):
        stack_observations([graphs[0], graphs[1][:2]])
