"""The `direct` runtime test planner: straight at the local goal, through the QP. It does not avoid
obstacles or other drones; it exists to exercise the runtime (scan -> plan -> trajectory) before a
trained model ships, and is named so everywhere."""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from agent.corridor import CorridorConfig, narrow_ladder, route_corridor, standoff
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput, local_goal
from agent.projection_daqp import make_projector
from agent.scan_guide import ScanGuideConfig, guide_for
from comms.trajectory import N_CONTROL_POINTS, q_from_control_points


class DirectPlanner:
    name = "direct"
    uses_layers = False
    privileged = False
    reads_scan = True

    def __init__(
        self,
        config: DroneConfig,
        warm_start: bool = True,
        corridor: CorridorConfig | None = None,
        goal_source: str = "straight",
        guide_every: int = 1,
        guide_phase: int = 0,
        qp: str = "proxqp",
        narrow_passages: bool = False,
    ) -> None:
        # "scan_guide" / "scan_memory": aim at agent/scan_guide.py's local goal around the scan's
        # returns (and, for scan_memory, the remembered ones) instead,
        # with the standoff the corridor will enforce (a guide through a gap the corridor refuses
        # parks the drone in front of it). guide_every, guide_phase: the guide searches its route on
        # one tick in guide_every (ScanGuideConfig.route_every, route_phase: a CPU saving).
        self.goal_source = goal_source
        # narrow_passages: where no route keeps the corridor's standoff (or a narrower one is much
        # shorter), the guide routes at the corridor's bare clearance and the corridor claims that
        # much room (agent/corridor.py for_route).
        wide = ScanGuideConfig().clearance_m if corridor is None else standoff(corridor)
        self.guide = guide_for(
            goal_source,
            config.sensing_range,
            clearance_m=wide,
            route_every=guide_every,
            route_phase=guide_phase,
            narrow_clearances_m=narrow_ladder(corridor) if narrow_passages else (),
        )
        self.config = config
        # With the scan corridor (agent/corridor.py) this is the geometric baseline the learned
        # planner is measured against: the straight line, kept inside the scan's free region.
        self.corridor = corridor
        self.projector = make_projector(qp, config.spline, config.limits, warm_start=warm_start)

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference:
        goal_rel = scan.goal - scan.position
        if self.guide is not None:
            # The corridor keeps the ramp to the full reach clear (ScanGuide.aim says why it is long).
            target = self.guide.aim(scan.points, goal_rel)
        else:
            target = local_goal(goal_rel, self.config.sensing_range)
        return Inference(q_star=self._arrive_at(target, self.config.sensing_range))

    @staticmethod
    def _ramp_to(target: np.ndarray) -> np.ndarray:
        """Control points evenly spaced on the segment to `target`, as q; the QP makes it feasible
        (the learned planner's base with PolicyConfig.q_base "goal"); _arrive_at with no reach."""
        return DirectPlanner._arrive_at(target, reach=0.0)

    @staticmethod
    def _arrive_at(target: np.ndarray, reach: float) -> np.ndarray:
        """`direct`'s guess: the even ramp to a target at the full reach; to a nearer one (the goal
        itself, within reach) the same pace along the segment, holding at the target once there.
        Why: the even ramp to a goal 2 m away asks for 2 m/s, to one 1 m away 1 m/s, so a drone
        replanning it every tick closes in exponentially (time constant one horizon) and spends
        ~2.3 s on its last 4 m; held at pace it takes ~1.3 s (the expert 1.2 s). Measured on
        forest-d10-n8 seed 0 along the guide (0.3 m, share 0.5, narrow passages): mean travel
        9.48 -> 8.57 s, the last 4 m 2.3 -> 1.3 s a drone."""
        target = np.asarray(target, float).reshape(1, 3)
        length = float(np.linalg.norm(target))
        pace = np.linspace(0.0, 1.0, N_CONTROL_POINTS)[:, None]
        if length > 1e-9:
            pace = np.minimum(1.0, pace * max(1.0, reach / length))
        return q_from_control_points(pace * target)

    def project(self, scan: ScanInput, inference: Inference) -> Plan:
        start = time.perf_counter()
        corridor = (
            None
            if self.corridor is None
            else route_corridor(scan.points, self.corridor, self.guide, scan.goal - scan.position)
        )
        projection = self.projector.project(
            inference.q_star, scan.velocity, scan.acceleration, inference.g, corridor
        )
        return Plan(projection.q, projection.status, {"qp": (time.perf_counter() - start) * 1e3})
