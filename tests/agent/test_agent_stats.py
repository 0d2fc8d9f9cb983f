"""AgentStats: the plan's CPU per stage, summed over plans and written as a mean per plan, and the
launcher's mean of those over agents."""

from __future__ import annotations

import numpy as np

from agent.node import AgentStats
from agent.planners.base import Plan, PlanStatus
from launch.run.summary import stage_cpu_means


def test_stage_cpu_is_a_mean_per_plan_of_the_cpu_entries_only():
    stats = AgentStats()
    for guide, qp in ((1.0, 0.5), (3.0, 0.25)):
        timings = {"total": 9.0, "cpu_guide": guide, "cpu_qp": qp}  # wall times are not stages
        stats.record(Plan(np.zeros(30), PlanStatus.OK, timings), elapsed_ms=9.0, cpu_ms=5.0)
    summary = stats.summary()
    assert summary["stage_cpu_ms"] == {"guide": 2.0, "qp": 0.375}
    assert AgentStats().summary()["stage_cpu_ms"] == {}  # no plan: no stage


def test_stage_cpu_means_over_the_agents_that_report_a_stage():
    agents = [{"stage_cpu_ms": {"guide": 2.0, "qp": 1.0}}, {"stage_cpu_ms": {"guide": 4.0}}, {}]
    assert stage_cpu_means(agents) == {"guide": 3.0, "qp": 1.0}
    assert stage_cpu_means([]) == {}
