"""The `direct` runtime test planner: straight at the local goal, through the QP. It does not avoid
obstacles or other drones; it exists to exercise the runtime (scan -> plan -> trajectory) before a
trained model ships, and is named so everywhere."""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from agent.corridor import CorridorConfig, scan_corridor
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput, local_goal
from agent.projection import Projector
from agent.trajectory import N_CONTROL_POINTS, q_from_control_points


class DirectPlanner:
    name = "direct"
    uses_layers = False

    def __init__(
        self, config: DroneConfig, warm_start: bool = True, corridor: CorridorConfig | None = None
    ) -> None:
        self.config = config
        # With the scan corridor (agent/corridor.py) this is the geometric baseline the learned
        # planner is measured against: the straight line, kept inside the scan's free region.
        self.corridor = corridor
        self.projector = Projector(config.spline, config.limits, warm_start=warm_start)
        self._ramp = np.linspace(0.0, 1.0, N_CONTROL_POINTS)[:, None]

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference:
        target = local_goal(scan.goal - scan.position, self.config.sensing_range)
        # Control points evenly spaced on the segment to the local goal; the QP makes it feasible.
        return Inference(q_star=q_from_control_points(self._ramp * target[None, :]))

    def project(self, scan: ScanInput, inference: Inference) -> Plan:
        start = time.perf_counter()
        corridor = None if self.corridor is None else scan_corridor(scan.points, self.corridor)
        projection = self.projector.project(
            inference.q_star, scan.velocity, scan.acceleration, inference.g, corridor
        )
        return Plan(projection.q, projection.status, {"qp": (time.perf_counter() - start) * 1e3})
