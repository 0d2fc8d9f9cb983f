"""Missions flown in process (launch/evaluation/inprocess.py) with the expert, and the guidance around
obstacles."""

import numpy as np
import pytest
from expert_test_helpers import DRONE, obstacles_msg, scenario

from agent.expert.guidance import Guidance
from agent.planners.base import Inference, Plan
from agent.planners.direct import DirectPlanner
from agent.planners.expert import ExpertPlanner
from comms.messages import PlanStatus
from launch.evaluation.inprocess import run_inprocess


def test_two_drones_pass_a_pillar_and_each_other_without_collision():
    # Head-on through a pillar standing between them on the straight line.
    expanded = scenario(
        [([-4.0, 0.0, 1.0], [4.0, 0.0, 1.0]), ([4.0, 0.1, 1.0], [-4.0, 0.1, 1.0])],
        [{"shape": "cylinder", "center": [0, 0, 1], "radius": 0.3, "half_length": 3.0, "axis": [0, 0, 1]}],
    )
    result = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i))
    assert result["success"], result["agents"]
    for a in result["agents"]:
        assert not a["collisions"]
        assert a["min_distance_obstacles_m"] >= DRONE.radius
        assert a["min_distance_agents_m"] >= 2 * DRONE.radius
    assert result["planner"] == "expert"
    assert result["measurements"]["plan_ms"]["n"] > 0


def test_a_moving_obstacle_crossing_the_path_is_avoided():
    expanded = scenario(
        [([-4.0, 0.0, 1.0], [4.0, 0.0, 1.0])],
        [
            {
                "shape": "sphere",
                "center": [0, 0, 1],
                "radius": 0.5,
                "motion": {"kind": "trefoil", "speed": 2.0, "width": 1.0},
            }
        ],
    )
    result = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i))
    assert result["success"], result["agents"]
    assert result["agents"][0]["min_distance_obstacles_m"] >= DRONE.radius


def test_in_process_runs_are_deterministic():
    expanded = scenario([([-3.0, 0.0, 1.0], [3.0, 0.0, 1.0]), ([3.0, 0.0, 1.2], [-3.0, 0.0, 1.2])], [])
    a = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i), max_ticks=20)
    b = run_inprocess(expanded, lambda i: ExpertPlanner(DRONE, i), max_ticks=20)
    a.pop("measurements"), b.pop("measurements")
    assert a == b


def test_guidance_leads_around_a_wall():
    # A wall across the straight line (x = 2, |y| < 3, |z| < 3); the path must go around its edge.
    msg = obstacles_msg([{"shape": "box", "center": [2.0, 0.0, 0.0], "half_size": [0.2, 3.0, 3.0]}])
    guide = Guidance(msg, start=np.zeros(3), goal=np.array([6.0, 0.0, 0.0]), clearance=0.3)
    point = guide.local_goal(np.zeros(3), 4.0)
    assert np.linalg.norm(point) == pytest.approx(4.0, abs=0.6)  # about R along the path
    assert max(abs(point[1]), abs(point[2])) > 2.0  # heading for an edge of the wall, not through it
    # Near the goal: the goal itself.
    np.testing.assert_allclose(guide.local_goal(np.array([5.0, 0.0, 0.0]), 4.0), [6.0, 0.0, 0.0])
    # Off the grid: the straight-line point.
    np.testing.assert_allclose(guide.local_goal(np.array([-50.0, 0.0, 0.0]), 4.0), [-46.0, 0.0, 0.0])


def test_guidance_goes_through_a_gap_until_told_it_is_stuck_there():
    # A wall at x = 2 with a 1.5 m gap around y = 0 (passable at the 2d clearance on the grid).
    msg = obstacles_msg(
        [
            {"shape": "box", "center": [2.0, -1.875, 0.0], "half_size": [0.2, 1.125, 3.0]},
            {"shape": "box", "center": [2.0, 1.875, 0.0], "half_size": [0.2, 1.125, 3.0]},
        ]
    )
    guide = Guidance(msg, start=np.zeros(3), goal=np.array([6.0, 0.0, 0.0]), clearance=0.3)
    through = guide.local_goal(np.zeros(3), 4.0)
    assert through[0] > 2.0 and abs(through[1]) < 0.75  # through the gap, seen from the start
    assert guide.visible(np.zeros(3), through)
    here = np.array([1.0, 0.0, 0.0])
    before = guide.cost[guide._cell(here)]
    assert guide.block_route(here) > 0
    # The grid route from here now avoids the blocked stretch (the gap spans all heights: it moves over).
    assert guide.cost[guide._cell(here)] > before + 0.5
    assert guide.visible(here, guide.local_goal(here, 4.0))


# A wall across everything the grid spans (x = 2) with one square hole, 1 m a side, round the x axis:
# the 0.5 m grid blocks every cell within 0.3 + 0.25 m of the wall, so it has no cell in the hole; the
# 0.25 m grid (0.3 + 0.125 m) has one line of cells through it.
HOLE = [
    {"shape": "box", "center": [2.0, -10.5, 0.0], "half_size": [0.2, 10.0, 20.0]},
    {"shape": "box", "center": [2.0, 10.5, 0.0], "half_size": [0.2, 10.0, 20.0]},
    {"shape": "box", "center": [2.0, 0.0, -10.5], "half_size": [0.2, 0.5, 10.0]},
    {"shape": "box", "center": [2.0, 0.0, 10.5], "half_size": [0.2, 0.5, 10.0]},
]


def test_a_hole_too_narrow_for_the_coarse_grid_is_found_on_the_fine_one():
    msg, start, goal = obstacles_msg(HOLE), np.zeros(3), np.array([6.0, 0.0, 0.0])
    assert not Guidance(msg, start, goal, clearance=0.3, resolution=0.5).reaches_goal(start)
    fine = Guidance(msg, start, goal, clearance=0.3, resolution=0.25)
    assert fine.reaches_goal(start)
    here = np.array([1.0, 0.0, 0.0])
    point = fine.local_goal(here, 4.0)
    assert point[0] > 2.0 and abs(point[1]) < 0.25  # through the hole
    # The hole is the only route: being stuck in front of it blocks nothing.
    assert fine.block_route(here) == 0
    assert fine.reaches_goal(here)


def test_the_expert_flies_through_a_hole_its_coarse_grid_misses():
    expanded = scenario([([-2.0, 0.0, 0.0], [6.0, 0.0, 0.0])], HOLE)
    made = []

    def make(i):
        made.append(ExpertPlanner(DRONE, i))
        return made[-1]

    result = run_inprocess(expanded, make)
    assert result["success"], result["agents"]
    assert made[0]._guidance.res == 0.25


def test_guidance_never_aims_through_an_obstacle_when_the_goal_is_near():
    msg = obstacles_msg([{"shape": "cylinder", "center": [1.5, 0, 0], "radius": 0.4, "half_length": 5.0}])
    guide = Guidance(msg, start=np.zeros(3), goal=np.array([3.0, 0.0, 0.0]), clearance=0.3)
    point = guide.local_goal(np.zeros(3), 4.0)  # the goal is 3 m away, behind the pillar
    assert guide.visible(np.zeros(3), point) and abs(point[1]) > 0.5


class _Recorder:
    """A planner that hovers and logs what it received and when (to pin the harness's tick order)."""

    name = "recorder"
    uses_layers = False
    privileged = True
    reads_scan = False

    def __init__(self, agent_id, log):
        self.agent_id, self.log, self.config = agent_id, log, DRONE

    def observe_obstacles(self, msg):
        self.log.append(("obstacles", self.agent_id, msg["tick"]))

    def observe_trajectory(self, sender, msg):
        self.log.append(("traj", self.agent_id, sender, msg["tick"]))

    def infer(self, scan, neighbours):
        self.log.append(("infer", self.agent_id, scan.tick))
        return Inference(q_star=np.zeros(30))

    def project(self, scan, inference):
        self.log.append(("project", self.agent_id, scan.tick))
        return Plan(np.zeros(30), PlanStatus.OK)


def test_harness_order_within_a_tick():
    log = []
    expanded = scenario([([0.0, 0.0, 1.0], [5.0, 0.0, 1.0]), ([0.0, 2.0, 1.0], [5.0, 2.0, 1.0])], [])
    run_inprocess(expanded, lambda i: _Recorder(i, log), max_ticks=2)
    tick1 = [e for e in log if e[-1] == 1]
    assert tick1 == [
        ("obstacles", 0, 1),
        ("obstacles", 1, 1),
        ("infer", 0, 1),
        ("infer", 1, 1),
        ("project", 0, 1),
        ("traj", 1, 0, 1),  # agent 0's tick-1 trajectory reaches agent 1 before it projects
        ("project", 1, 1),
        ("traj", 0, 1, 1),
    ]


def test_harness_flies_a_non_privileged_planner_with_lidar():
    expanded = scenario([([-5.0, -3.0, 2.0], [5.0, -3.0, 2.0]), ([5.0, 3.0, 2.0], [-5.0, 3.0, 2.0])], [])
    result = run_inprocess(expanded, lambda i: DirectPlanner(DRONE))
    assert result["success"] and result["planner"] == "direct"


def test_sensed_guidance_holds_only_the_obstacles_within_range():
    from agent.expert.guidance import select_obstacles, static_within

    msg = obstacles_msg(
        [
            {"shape": "cylinder", "center": [2, 0, 0], "radius": 0.3, "half_length": 3.0},  # 1.7 m away
            {"shape": "sphere", "center": [0, 9, 0], "radius": 0.5},  # 8.5 m away
            {"shape": "box", "center": [0, 0, -4.4], "half_size": [1, 1, 0.1]},  # 4.3 m away
            {"shape": "sphere", "center": [0, 1, 0], "radius": 0.2, "motion": {"width": 1.0, "speed": 1.0}},
        ]
    )
    near = static_within(msg, np.zeros(3), 4.5)
    assert near.tolist() == [0, 2]  # the moving sphere is never part of the static guide
    subset = select_obstacles(msg, near)
    assert subset["shapes"].tolist() == [msg["shapes"][0], msg["shapes"][2]]
    assert subset["centers"].shape == (2, 3) and subset["t"] == msg["t"]


def test_sensed_guidance_flies_round_a_wall_and_rebuilds_as_it_sees_more():
    from agent.expert.config import ExpertConfig

    # The sensed guide's grid reaches sensed_padding_m (2 m) beyond the box of drone and goal: a wall
    # wider than that would leave it no way round (a known limit, docs/limitations.md).
    wall = {"shape": "box", "center": [0, 0, 1], "half_size": [0.2, 1.2, 1.2]}
    expanded = scenario([([-6.0, 0.0, 1.0], [6.0, 0.0, 1.0])], [wall])
    made = []

    def make(i):
        made.append(ExpertPlanner(DRONE, i, expert_config=ExpertConfig(guidance_scope="sensed")))
        return made[-1]

    result = run_inprocess(expanded, make)
    assert result["success"], result["agents"]
    # Built once with nothing in range (the wall is 5.8 m away), again once it came within R + 0.5.
    assert made[0].guidance_builds >= 2
    with pytest.raises(ValueError, match="guidance_scope"):
        ExpertConfig(guidance_scope="everything")
