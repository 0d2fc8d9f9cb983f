"""The scan corridor: every point of the scan at least the clearance outside it, the drone inside
it when the scan allows, and the projection keeps the whole sampled trajectory inside."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from agent.corridor import CorridorConfig, scan_corridor
from agent.projection import Limits, Projector
from comms.messages import PlanStatus
from comms.trajectory import BSpline, control_points_from_q, q_from_control_points

SPLINE = BSpline(1.0)
LIMITS = Limits(v_max=[3.5, 3.5, 3.5], a_max=[20.0, 20.0, 9.6])


def trunk_cloud(rng, centre_xy, radius=0.2, n=400):
    """Returns of a vertical cylinder's surface, seen from the origin (its near half)."""
    cx, cy = centre_xy
    facing = np.arctan2(-cy, -cx)
    theta = facing + rng.uniform(-np.pi / 2, np.pi / 2, n)
    z = rng.uniform(-2.0, 2.0, n)
    return np.stack([cx + radius * np.cos(theta), cy + radius * np.sin(theta), z], axis=1)


def forest_scan(seed):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-3.5, 3.5, (8, 2))
    centres = centres[np.linalg.norm(centres, axis=1) > 0.9]
    return np.vstack([trunk_cloud(rng, c) for c in centres])


@pytest.mark.parametrize("seed", range(5))
def test_every_point_keeps_the_clearance_from_the_corridor(seed):
    points = forest_scan(seed)
    config = CorridorConfig(clearance_m=0.3, max_planes=200)
    corridor = scan_corridor(points, config)
    assert corridor.complete
    assert corridor.violation(np.zeros((1, 3)))[0] == 0.0, "the drone is inside its own corridor"
    # Dense samples of the box: those inside the corridor are all >= clearance from every point.
    samples = np.random.default_rng(100 + seed).uniform(-4, 4, (200_000, 3))
    inside = samples[corridor.violation(samples) == 0.0]
    assert len(inside) > 1000
    nearest, _ = cKDTree(points).query(inside)
    assert nearest.min() >= config.clearance_m - 1e-9


def test_a_capped_corridor_says_it_is_incomplete():
    points = forest_scan(0)
    corridor = scan_corridor(points, CorridorConfig(max_planes=1))
    assert corridor.n_planes == 1 and not corridor.complete


def test_empty_and_bad_scans():
    corridor = scan_corridor(np.zeros((0, 3)), CorridorConfig())
    assert corridor.n_planes == 0 and corridor.complete
    with pytest.raises(ValueError, match="NaN"):
        scan_corridor(np.array([[1.0, np.nan, 0.0]]), CorridorConfig())
    with pytest.raises(ValueError, match="clearance_m"):
        CorridorConfig(clearance_m=0.0)


def test_projection_keeps_the_trajectory_inside_the_corridor():
    """A guess straight through a trunk 1.2 m ahead: projected inside the corridor, the sampled
    trajectory keeps the clearance from every return; without it, it passes through the trunk."""
    rng = np.random.default_rng(7)
    points = trunk_cloud(rng, (1.2, 0.05))
    config = CorridorConfig(clearance_m=0.3)
    corridor = scan_corridor(points, config)
    projector = Projector(SPLINE, LIMITS, warm_start=False)
    ramp = np.linspace(0.0, 1.0, 10)[:, None]
    q_star = q_from_control_points(ramp * np.array([3.0, 0.0, 0.0]))
    v0, a0 = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    tree = cKDTree(points)
    t = np.linspace(0.0, 1.0, 400)

    free = projector.project(q_star, v0, a0)
    assert tree.query(SPLINE.evaluate(control_points_from_q(free.q), t))[0].min() < 0.1

    kept = projector.project(q_star, v0, a0, corridor=corridor)
    assert kept.status is PlanStatus.OK
    clearance = tree.query(SPLINE.evaluate(control_points_from_q(kept.q), t))[0].min()
    assert clearance >= config.clearance_m - 1e-3
    speed = np.abs(SPLINE.evaluate(control_points_from_q(kept.q), t, 1))
    assert np.all(speed <= LIMITS.v_max + 1e-3)


def test_corridor_outranks_the_learned_row():
    """A learned row that cannot hold (it contradicts the initial velocity) is dropped (FALLBACK);
    the corridor is kept."""
    rng = np.random.default_rng(8)
    points = trunk_cloud(rng, (1.0, 0.0))
    corridor = scan_corridor(points, CorridorConfig(clearance_m=0.3))
    projector = Projector(SPLINE, LIMITS, warm_start=False)
    g = np.zeros(30)
    g[1] = 1.0  # g^T q = the second x control point, pinned > 0 by v0
    q_star = q_from_control_points(np.linspace(0, 1, 10)[:, None] * np.array([3.0, 0.0, 0.0]))
    result = projector.project(q_star, np.array([2.0, 0.0, 0.0]), np.zeros(3), g=g, corridor=corridor)
    assert result.status is PlanStatus.FALLBACK
    assert corridor.violation(control_points_from_q(result.q)[3:]).max() <= 1e-3


def test_a_corridor_too_close_to_stop_in_is_relaxed_before_braking():
    """At 3 m/s towards a wall 0.6 m ahead, the drone cannot stop 0.3 m short of it but can stop
    0.15 m short: the projection keeps half the clearance (FALLBACK); 0.4 m ahead it brakes."""
    projector = Projector(SPLINE, LIMITS, warm_start=False)
    q_star = q_from_control_points(np.linspace(0, 1, 10)[:, None] * np.array([3.0, 0.0, 0.0]))
    v0 = np.array([3.0, 0.0, 0.0])
    wall = scan_corridor(np.array([[0.6, 0.0, 0.0]]), CorridorConfig(clearance_m=0.3))
    result = projector.project(q_star, v0, np.zeros(3), corridor=wall)
    assert result.status is PlanStatus.FALLBACK
    assert wall.violation(control_points_from_q(result.q)[3:]).max() > 1e-3  # the full one broken
    assert wall.relaxed(0.15).violation(control_points_from_q(result.q)[3:]).max() <= 1e-3
    closer = scan_corridor(np.array([[0.4, 0.0, 0.0]]), CorridorConfig(clearance_m=0.3))
    assert projector.project(q_star, v0, np.zeros(3), corridor=closer).status is PlanStatus.BRAKING


def test_the_corridor_claims_what_a_narrow_route_needs():
    from agent.corridor import for_route, narrow_ladder, standoff

    base = CorridorConfig(clearance_m=0.3, share=0.5)
    assert standoff(base) == pytest.approx(0.6)
    assert narrow_ladder(base) == (0.3,)
    assert narrow_ladder(None) == () and narrow_ladder(CorridorConfig(clearance_m=0.3, share=1.0)) == ()
    assert for_route(base, 0.6) is base and for_route(base, 0.9) is base
    assert for_route(base, 0.4).share == pytest.approx(0.75)
    assert standoff(for_route(base, 0.4)) == pytest.approx(0.4)
    assert for_route(base, 0.3).share == 1.0 and for_route(base, 0.1).share == 1.0


def test_a_narrow_route_raises_the_share_of_steady_planes_only():
    """In a narrow passage the planes of a pillar seen for a while claim what the route needs (share
    1 at a 0.3 m route); a return that has just appeared (a drone flying at this one) keeps 0.5."""
    from agent.corridor import STEADY_TICKS, route_corridor
    from agent.scan_guide import ScanGuideConfig, guide_for

    base = CorridorConfig(clearance_m=0.3, share=0.5)
    guide = guide_for("scan_memory", 4.0, clearance_m=0.6, narrow_clearances_m=(0.3,))
    goal = np.array([8.0, 0.0, 0.0])
    ticks = np.arange(-4.0, 4.01, 0.05)
    y, z = np.meshgrid(ticks, ticks, indexing="ij")
    plate = np.stack([np.full(y.size, 1.0), y.ravel(), z.ravel()], axis=1)  # a wall across the way
    plate = plate[(np.hypot(plate[:, 1], plate[:, 2]) >= 0.5) & (np.linalg.norm(plate, axis=1) <= 4.0)]
    pillars = plate  # with a hole 0.5 m from its rim straight ahead: only a narrow route
    for _ in range(STEADY_TICKS):
        guide(pillars, goal)
    assert guide.route_clearance_m == 0.3
    drone = np.array([[0.5, 0.8, 0.0]])  # just appeared, beside the way
    points = np.vstack([pillars, drone])
    guide(points, goal)
    corridor = route_corridor(points, base, guide, goal)
    shares = np.broadcast_to(corridor.share, (corridor.n_planes,))
    by_point = dict(zip(corridor.plane_points.tolist(), shares.tolist(), strict=True))
    assert by_point[len(pillars)] == 0.5  # the newcomer's plane
    assert {s for k, s in by_point.items() if k < len(pillars)} == {1.0}
    # Without a narrow ladder the corridor is the plain one.
    plain = route_corridor(points, base, guide_for("scan_memory", 4.0), goal)
    assert np.all(plain.share == 0.5)
    assert ScanGuideConfig().narrow_clearances_m == ()
