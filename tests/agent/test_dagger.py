"""DAgger's planner: the learner flies, the expert labels every visited state and takes over when the
learner's plan comes too close to an obstacle. The `direct` planner stands in for a learner that
has learnt nothing (it flies straight at the goal, through the pillar)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from agent.planners.dagger import DaggerPlanner
from agent.planners.direct import DirectPlanner
from agent.planners.expert import ExpertPlanner
from launch.evaluation.inprocess import run_inprocess

sys.path.insert(0, str(Path(__file__).parent / "expert"))
from expert_test_helpers import DRONE, scenario  # noqa: E402

PILLAR = {"shape": "cylinder", "center": [0, 0, 1], "radius": 0.3, "half_length": 3.0, "axis": [0, 0, 1]}


def _fly(make):
    plans = []
    result = run_inprocess(
        scenario([([-4.0, 0.0, 1.0], [4.0, 0.0, 1.0])], [PILLAR], timeout_s=8),
        make,
        on_tick=lambda world, scans, p: plans.append(p[0]),
    )
    return result, plans


def test_the_straight_flyer_alone_hits_the_pillar():
    result, _ = _fly(lambda i: DirectPlanner(DRONE, warm_start=False))
    assert result["agents"][0]["collisions"]


def test_the_expert_takes_over_before_the_pillar_and_labels_every_tick():
    made = []

    def make(i):
        made.append(DaggerPlanner(DirectPlanner(DRONE, warm_start=False), ExpertPlanner(DRONE, i), 0.3))
        return made[-1]

    result, plans = _fly(make)
    dagger = made[0]
    assert result["success"] and not result["agents"][0]["collisions"], result["agents"]
    # The learner flew most of the open stretch; the expert stepped in near the pillar only.
    assert 0 < dagger.takeovers < dagger.ticks
    assert sum(p.took_over for p in plans) == dagger.takeovers
    flown_by_learner = [p for p in plans if not p.took_over]
    assert flown_by_learner and all(p.label_q is not None and p.label_q.shape == (30,) for p in plans)
    # On a take-over the committed plan is the label; otherwise they differ (the expert bends away).
    assert all(np.array_equal(p.q, p.label_q) for p in plans if p.took_over)
    assert any(not np.allclose(p.q, p.label_q) for p in flown_by_learner)
