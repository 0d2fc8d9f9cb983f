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
from agent.scan_guide import MEMORY_CALLS, ScanGuide, ScanGuideConfig, guide_for, scan_local_goal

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
    with pytest.raises(ValueError, match="memory_calls"):
        ScanGuideConfig(memory_calls=-1)
    with pytest.raises(ValueError, match="memory_hits"):
        ScanGuideConfig(memory_hits=0)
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


def heading_deg(target):
    return float(np.degrees(np.arctan2(np.hypot(target[1], target[2]), target[0])))


def test_the_point_memory_keeps_a_hidden_wall_where_it_was_seen():
    """A wall in the way seen for memory_hits ticks, then out of sight (the scan empty) while the
    drone moves 0.5 m towards it: with the memory the guide still goes round it, in the world
    frame; memoryless it heads straight at it; after memory_calls ticks unseen it is forgotten."""
    goal = np.array([15.0, 0.0, 0.0])
    points = wall((2.0, 0.3), 1.5)
    config = ScanGuideConfig(memory_calls=20, memory_hits=3)
    guide = ScanGuide(R, config)
    for _ in range(3):
        seen = guide(points, goal)
    assert heading_deg(seen) > 20.0
    moved = np.array([0.5, 0.0, 0.0])
    hidden = guide(np.zeros((0, 3)), goal - moved)
    assert heading_deg(hidden) > 20.0 and np.sign(hidden[1]) == np.sign(seen[1])
    assert clearance_along(points - moved, hidden) >= config.clearance_m - config.memory_voxel_m
    np.testing.assert_allclose(ScanGuide(R)(np.zeros((0, 3)), goal - moved), local_goal(goal - moved, R))
    for _ in range(config.memory_calls):
        last = guide(np.zeros((0, 3)), goal - moved)
    np.testing.assert_allclose(last, local_goal(goal - moved, R))


def test_a_return_seen_in_fewer_ticks_than_memory_hits_leaves_no_trail():
    """What flies through (another drone) is seen at a place for a tick or two: not remembered."""
    goal = np.array([15.0, 0.0, 0.0])
    guide = ScanGuide(R, ScanGuideConfig(memory_calls=20, memory_hits=3))
    for _ in range(2):
        guide(wall((2.0, 0.3), 1.5), goal)
    np.testing.assert_allclose(guide(np.zeros((0, 3)), goal), local_goal(goal, R))


@pytest.mark.parametrize("source", ["scan_guide", "scan_memory"])
def test_training_and_runtime_show_the_same_guided_goal(source):
    """features.goal_targets (training, over a drone's samples in order) and LearnedPolicy (one
    guide per drone, tick by tick) must give the network the same goal feature, memory included:
    the wall is in the first four scans only."""
    config = PolicyConfig(
        n_points=800,
        goal_source=source,
        pointnet_widths=(8, 16),
        tnet_widths=(8,),
        traj_widths=(16, 30),
        collision_widths=(16,),
        point_encoder="pointnet_maxpool",
    )
    scans = [wall((2.0, y), 1.5, seed=k) for k, y in enumerate((0.3, 0.1, -0.1, -0.3))] + [
        np.zeros((0, 3))
    ] * 2
    goals = np.array([[15.0 - 0.1 * k, 0.0, 0.0] for k in range(6)])
    trained = goal_targets(scans, goals, config)
    policy = LearnedPolicy.from_model(PolicyNet(config), tune_allocator=False)
    flown = [
        policy.plan(p, np.zeros(3), np.zeros(3), [1.0, 0, 0, 0], g).goal_target
        for p, g in zip(scans, goals, strict=True)
    ]
    np.testing.assert_allclose(np.array(flown), trained)
    assert np.all(trained[:4, 1] < 0)  # kept the first side throughout
    hidden = [heading_deg(t) for t in trained[4:]]
    if source == "scan_memory":
        assert min(hidden) > 20.0  # still round the remembered walls
    else:
        np.testing.assert_allclose(trained[4:], [local_goal(g, R) for g in goals[4:]])
    np.testing.assert_allclose(goal_targets(scans, goals, config.replace(goal_source="straight")), goals)


def test_each_goal_source_names_its_guide():
    assert guide_for("straight", R) is None
    assert guide_for("scan_guide", R).config.memory_calls == 0
    memory = guide_for("scan_memory", R, clearance_m=0.5)
    assert memory.config.memory_calls == MEMORY_CALLS and memory.config.clearance_m == 0.5
    with pytest.raises(ValueError, match="goal_source"):
        guide_for("teleport", R)


def plate_with_hole(x=1.5, hole_radius=0.5, spacing=0.05):
    """The returns of a plate across the drone's way at `x`, with a round hole on the line to the
    goal: what a scan sees of a passage narrower than the guide's standoff (within R only)."""
    ticks = np.arange(-4.0, 4.0 + 1e-9, spacing)
    y, z = np.meshgrid(ticks, ticks, indexing="ij")
    pts = np.stack([np.full(y.size, x), y.ravel(), z.ravel()], axis=1)
    pts = pts[np.hypot(pts[:, 1], pts[:, 2]) >= hole_radius]
    return pts[np.linalg.norm(pts, axis=1) <= R]


def test_a_narrow_passage_is_taken_only_with_the_narrow_ladder():
    """The hole keeps 0.5 m from the plate: no cell is 0.85 m clear (0.6 m standoff plus half a
    cell), so the standard guide heads for the plate's edge; with a 0.3 m fallback it aims through
    the hole and says that its route keeps 0.3 m."""
    points, goal = plate_with_hole(), np.array([8.0, 0.0, 0.0])
    wide = ScanGuide(R, ScanGuideConfig())
    target = wide(points, goal)
    assert wide.route_clearance_m == 0.6
    assert np.hypot(target[1], target[2]) > 1.0  # round the plate
    narrow = ScanGuide(R, ScanGuideConfig(narrow_clearances_m=(0.3,)))
    target = narrow(points, goal)
    assert narrow.route_clearance_m == 0.3
    assert target[0] > 1.5 and np.hypot(target[1], target[2]) < 0.3  # through the hole
    assert clearance_along(points, target) >= 0.3 - 1e-3


def test_the_narrow_ladder_changes_nothing_where_the_wide_route_is_as_short():
    """A wall the drone can go round at the full standoff: the ladder's route is the standard one."""
    points, goal = wall((2.0, 0.0), 1.0), np.array([8.0, 0.0, 0.0])
    plain = ScanGuide(R, ScanGuideConfig())
    laddered = ScanGuide(R, ScanGuideConfig(narrow_clearances_m=(0.3,)))
    np.testing.assert_array_equal(plain(points, goal), laddered(points, goal))
    assert laddered.route_clearance_m == 0.6


def test_a_remembered_narrow_passage_stays_open_with_exact_memory():
    """The hole seen for memory_hits ticks, then out of sight: remembered as voxel centres, its rim
    moves up to 0.17 m inwards and closes the 0.3 m route; remembered as the returns themselves,
    the guide still aims through it. guide_for keeps exact returns wherever it has a narrow ladder."""
    points, goal = plate_with_hole(hole_radius=0.5), np.array([8.0, 0.0, 0.0])
    targets = {}
    for exact in (False, True):
        config = ScanGuideConfig(
            memory_calls=20, memory_hits=3, narrow_clearances_m=(0.3,), memory_exact=exact
        )
        guide = ScanGuide(R, config)
        for _ in range(config.memory_hits):
            guide(points, goal)
        targets[exact] = guide(np.zeros((0, 3)), goal)
        assert guide.route_clearance_m == (0.3 if exact else 0.6)
    assert np.hypot(*targets[False][1:]) > 1.0  # round the plate
    assert targets[True][0] > 1.5 and np.hypot(*targets[True][1:]) < 0.3  # through the hole
    assert clearance_along(points, targets[True]) >= 0.3 - 1e-3
    assert guide_for("scan_memory", R, narrow_clearances_m=(0.3,)).config.memory_exact
    assert not guide_for("scan_memory", R).config.memory_exact


@pytest.mark.parametrize("ladder", [(0.7,), (0.3, 0.45), (0.0,), (float("nan"),)])
def test_a_bad_narrow_ladder_is_refused(ladder):
    with pytest.raises(ValueError, match="narrow_clearances_m"):
        ScanGuideConfig(narrow_clearances_m=ladder)


def test_steady_returns_are_those_that_stayed_put():
    """A plate seen every tick is steady after STEADY-many ticks; a sphere of returns moving 0.15 m a
    tick (2.25 m/s) never is; without a memory nothing is."""
    guide = guide_for("scan_memory", R)
    goal = np.array([8.0, 0.0, 0.0])
    plate = plate_with_hole(x=2.0)
    rng = np.random.default_rng(0)
    ball = rng.normal(size=(200, 3))
    ball = 0.2 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    for tick in range(10):
        mover = ball + np.array([1.0, -1.5 + 0.15 * tick, 0.5])
        points = np.vstack([plate, mover])
        guide(points, goal)
        steady = guide.steady(points, goal, ticks=8)
        assert not steady[len(plate) :].any()
        assert steady[: len(plate)].all() == (tick >= 7)
    memoryless = guide_for("scan_guide", R)
    memoryless(plate, goal)
    assert not memoryless.steady(plate, goal, ticks=1).any()
