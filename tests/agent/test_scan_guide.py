"""The scan guide: the straight goal when nothing is in the way, a local goal around what blocks it
otherwise, always in sight of the drone with the clearance, and the same answer from the features."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from agent.planners.base import local_goal
from agent.policy.config import ConfigError, PolicyConfig
from agent.policy.features import goal_targets
from agent.policy.model import PolicyNet
from agent.policy.runtime import LearnedPolicy
from agent.scan_guide import ScanGuide, ScanGuideConfig, scan_local_goal

R = 4.0


def wall(centre_xy, half_width, n=600, seed=0):
    """Returns of a vertical wall facing the origin (a wide trunk), `half_width` m each side."""
    rng = np.random.default_rng(seed)
    cx, cy = centre_xy
    along = np.array([-cy, cx]) / np.hypot(cx, cy)
    s = rng.uniform(-half_width, half_width, n)
    z = rng.uniform(-3.0, 3.0, n)
    return np.stack([cx + s * along[0], cy + s * along[1], z], axis=1)


def clearance_along(points, target, steps=200):
    u = np.linspace(0.0, 1.0, steps)[:, None]
    return float(cKDTree(points).query(u * target[None])[0].min())


def test_no_returns_give_the_straight_goal():
    goal = np.array([12.0, 3.0, -1.0])
    np.testing.assert_allclose(scan_local_goal(np.zeros((0, 3)), goal, R), local_goal(goal, R))


def test_an_obstacle_off_the_line_changes_nothing():
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((0.0, 2.5), 0.5)  # beside the route, 2.5 m to the left
    np.testing.assert_allclose(scan_local_goal(points, goal, R), local_goal(goal, R))


def test_a_visible_goal_within_range_is_the_goal():
    goal = np.array([2.0, 1.0, 0.5])
    np.testing.assert_allclose(scan_local_goal(wall((0.0, -2.0), 0.5), goal, R), goal)


@pytest.mark.parametrize("offset", [-0.4, 0.3])
def test_a_wall_in_the_way_is_flown_around_in_sight(offset):
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((2.0, offset), 1.5)  # across the route 2 m ahead, a little off centre
    target = scan_local_goal(points, goal, R)
    assert np.linalg.norm(target) <= R + 1e-9
    # It turns away from the goal's straight line, and the drone sees it with the clearance.
    heading = np.degrees(np.arctan2(np.hypot(target[1], target[2]), target[0]))
    assert heading > 20.0
    assert clearance_along(points, target) >= ScanGuideConfig().clearance_m - 1e-3
    # Around the nearer end: a wall shifted to -y by `offset` ends nearer the line on the +y side
    # (the guide could also go over or under; here the wall is 6 m tall, so it goes round).
    assert np.sign(target[1]) == -np.sign(offset) and abs(target[1]) > abs(target[2])


def test_the_aim_is_the_targets_direction_at_the_full_reach():
    points = wall((2.0, 0.3), 1.5)
    far, near = np.array([15.0, 0.0, 0.0]), np.array([2.5, 0.2, 0.0])
    for goal, reach in ((far, R), (near, float(np.linalg.norm(near)))):
        target, aim = ScanGuide(R)(points, goal), ScanGuide(R).aim(points, goal)
        assert np.linalg.norm(aim) == pytest.approx(reach)
        cos = aim @ target / (np.linalg.norm(aim) * np.linalg.norm(target))
        assert cos == pytest.approx(1.0)
    # Nothing in the way: the straight goal on the R-sphere, as the straight goal feature.
    np.testing.assert_allclose(ScanGuide(R).aim(np.zeros((0, 3)), far), local_goal(far, R))


def test_non_finite_returns_are_ignored():
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((2.0, 0.3), 1.5)
    dirty = np.vstack([points, [[np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0]]])
    np.testing.assert_allclose(scan_local_goal(dirty, goal, R), scan_local_goal(points, goal, R))


def test_a_drone_inside_the_clearance_still_gets_a_way_out():
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((0.25, 0.0), 1.5)  # 0.25 m ahead: closer than the 0.3 m clearance
    target = scan_local_goal(points, goal, R)
    assert np.all(np.isfinite(target)) and np.linalg.norm(target) > 0.1
    assert target[0] < 0.25  # not through the wall


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="resolution_m"):
        ScanGuideConfig(resolution_m=0.0)
    with pytest.raises(ValueError, match="keep_route"):
        ScanGuideConfig(keep_route=-1.0)
    with pytest.raises(ConfigError, match="goal_source"):
        PolicyConfig(goal_source="teleport")


def test_the_guide_keeps_its_route_round_a_trunk_square_on():
    """A wall dead ahead, exactly symmetric: memoryless, the side is a tie; with the memory, a drone
    told one side keeps it while the wall shifts a little towards that side."""
    goal = np.array([15.0, 0.0, 0.0])
    guide = ScanGuide(R)
    first = guide(wall((2.0, 0.3), 1.5), goal)  # nearer end at -y
    assert first[1] < 0
    # The wall now shifted so that +y is 0.6 m nearer: the memoryless guide switches, ScanGuide not.
    shifted = wall((2.0, -0.3), 1.5)
    assert scan_local_goal(shifted, goal, R)[1] > 0
    assert guide(shifted, goal)[1] < 0
    guide.reset()
    assert guide(shifted, goal)[1] > 0


def test_a_drone_that_makes_no_headway_gets_its_route_blocked():
    """Held in front of a wall (the same scan and goal every tick, so no progress), the guide blocks
    where it was heading after stuck_calls ticks and turns to another way round."""
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((2.0, 0.3), 1.5)
    config = ScanGuideConfig(stuck_calls=10)
    guide = ScanGuide(R, config)
    first = [guide(points, goal) for _ in range(10)]
    assert guide.blocks == 0 and all(np.allclose(t, first[0]) for t in first)
    after = guide(points, goal)
    assert guide.blocks == 1
    assert np.linalg.norm(after - first[0]) > config.block_radius_m
    assert clearance_along(points, after) >= config.clearance_m - 1e-3
    guide.reset()
    np.testing.assert_allclose(guide(points, goal), first[0])


def test_training_and_runtime_show_the_same_guided_goal():
    """features.goal_targets (training, over a drone's samples in order) and LearnedPolicy (one
    guide per drone, tick by tick) must give the network the same goal feature."""
    config = PolicyConfig(
        n_points=800,
        goal_source="scan_guide",
        pointnet_widths=(8, 16),
        tnet_widths=(8,),
        traj_widths=(16, 30),
        collision_widths=(16,),
        point_encoder="pointnet_maxpool",
    )
    scans = [wall((2.0, y), 1.5, seed=k) for k, y in enumerate((0.3, 0.1, -0.1, -0.3))]
    goals = np.array([[15.0 - k, 0.0, 0.0] for k in range(4)])
    trained = goal_targets(scans, goals, config)
    policy = LearnedPolicy.from_model(PolicyNet(config), tune_allocator=False)
    flown = [
        policy.plan(p, np.zeros(3), np.zeros(3), [1.0, 0, 0, 0], g).goal_target
        for p, g in zip(scans, goals, strict=True)
    ]
    np.testing.assert_allclose(np.array(flown), trained)
    assert np.all(trained[:, 1] < 0)  # kept the first side throughout
    np.testing.assert_allclose(goal_targets(scans, goals, config.replace(goal_source="straight")), goals)
