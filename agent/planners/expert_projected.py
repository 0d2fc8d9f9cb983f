"""`expert-projected`, a planner flown in process only (launch/evaluate.py, the study): the expert's
label sent down the learned planner's output path. No agent process flies it."""

from __future__ import annotations

from typing import Any

from agent.planners.base import Inference, Plan, ScanInput
from agent.planners.expert import ExpertPlanner
from agent.projection import Projector
from comms.trajectory import control_points_from_q


class ExpertThroughProjection:
    """The ladder's first rung: the expert's label (its q from the current state, what the network
    is trained to output) sent down the learned planner's output path, the eq. (1) projection with
    the limits only. If this does not fly, no imitation of the labels can."""

    name = "expert-projected"
    uses_layers = False
    privileged = True

    def __init__(self, expert: ExpertPlanner) -> None:
        self.expert = expert
        self.config = expert.config
        self.projector = Projector(expert.config.spline, expert.config.limits, warm_start=False)

    @property
    def reads_scan(self) -> bool:
        return self.expert.reads_scan

    def observe_obstacles(self, msg: Any) -> None:
        self.expert.observe_obstacles(msg)

    def observe_trajectory(self, sender: int, msg: Any) -> None:
        self.expert.observe_trajectory(sender, msg)

    def infer(self, scan: ScanInput, neighbours: Any) -> Inference:
        return self.expert.infer(scan, neighbours)

    def project(self, scan: ScanInput, inference: Inference) -> Plan:
        label = self.expert.project(scan, inference)
        projection = self.projector.project(label.q, scan.velocity, scan.acceleration)
        self.expert.adopt(scan, control_points_from_q(projection.q) + scan.position[None, :])
        return Plan(projection.q, projection.status, label.timings)
