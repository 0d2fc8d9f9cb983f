"""DAgger's planner (data collection only, launch/collect.py --dagger): the learner flies, the
privileged expert labels every state the learner visits, and takes over when the learner's plan is
about to come too close to something (so a rollout is not lost at the learner's first mistake).

Each tick both plan from the same state: the learner as the runtime does (network + projection, its
neighbours' layer messages), the expert with its privileged feed (exact obstacles, the others'
committed trajectories). The learner's plan is committed if the expert's hull test finds it at least
`takeover_margin_m` from every obstacle (and 2d from every other drone) over its first
`check_segments` segments; otherwise the expert's is. Either way the expert's plan from this state
is the sample's label (DaggerPlan.label_q), and the expert is told what was really committed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from agent.planners.base import Inference, Plan, ScanInput
from agent.planners.expert import ExpertPlanner
from agent.planners.learned import LearnedPlanner
from comms.trajectory import control_points_from_q


@dataclass(frozen=True)
class DaggerPlan(Plan):
    """The committed plan (the learner's, or the expert's on a take-over) and the expert's label."""

    label_q: np.ndarray | None = None  # (30,) the expert's q from this state
    label_status: str = ""  # the expert's plan status (ok: a fresh plan; previous: a refit)
    took_over: bool = False


class DaggerPlanner:
    name = "dagger"
    uses_layers = True  # the learner's layer messages
    privileged = False  # the learner needs its LiDAR
    reads_scan = True

    def __init__(
        self,
        learner: LearnedPlanner,
        expert: ExpertPlanner,
        takeover_margin_m: float,
        check_segments: int = 3,
    ) -> None:
        if takeover_margin_m <= 0:
            raise ValueError(f"the take-over margin must be positive metres, got {takeover_margin_m}")
        self.learner = learner
        self.expert = expert
        self.takeover_margin_m = float(takeover_margin_m)
        self.check_segments = int(check_segments)
        self.config = learner.config
        self.takeovers = 0
        self.ticks = 0
        self._expert_inference: Inference | None = None

    def observe_obstacles(self, msg: Mapping) -> None:
        self.expert.observe_obstacles(msg)

    def observe_trajectory(self, sender: int, msg: Mapping) -> None:
        self.expert.observe_trajectory(sender, msg)

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference:
        self._expert_inference = self.expert.infer(scan, {})
        return self.learner.infer(scan, neighbours)

    def project(self, scan: ScanInput, inference: Inference) -> DaggerPlan:
        assert self._expert_inference is not None, "infer must come before project"
        label = self.expert.project(scan, self._expert_inference)
        flown = self.learner.project(scan, inference)
        cp = control_points_from_q(flown.q)
        self.ticks += 1
        if self.expert.clear_of(scan, cp, self.takeover_margin_m, self.check_segments):
            self.expert.adopt(scan, cp + scan.position[None, :])
            return DaggerPlan(
                flown.q, flown.status, flown.timings, label_q=label.q, label_status=label.status.value
            )
        self.takeovers += 1
        return DaggerPlan(
            label.q,
            label.status,
            label.timings,
            label.t0,
            label.control_points_world,
            label.duration,
            label_q=label.q,
            label_status=label.status.value,
            took_over=True,
        )
