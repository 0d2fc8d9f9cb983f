"""The `learned` planner: the paper's network (agent/policy) then the QP projection of eq. (1).

It refuses to start without a checkpoint: random weights never fly by default.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from agent.corridor import CorridorConfig, narrow_ladder, route_corridor
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput
from agent.policy.checkpoint import drone_mismatch
from agent.policy.runtime import LearnedPolicy
from agent.projection_daqp import make_projector


class LearnedPlanner:
    name = "learned"
    uses_layers = True
    privileged = False
    reads_scan = True

    def __init__(
        self,
        config: DroneConfig,
        checkpoint: str | Path | None,
        warm_start: bool = True,
        constraint_row: bool = True,
        corridor: CorridorConfig | None = None,
        goal_source: str | None = None,
        guide_every: int = 1,
        guide_phase: int = 0,
        qp: str = "proxqp",
        gnn_layers: str = "torch",
        narrow_passages: bool = False,
    ) -> None:
        if checkpoint is None:
            raise ValueError(
                "the learned planner needs a trained checkpoint (--checkpoint PATH); "
                "none was given, and random weights never fly by default"
            )
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"checkpoint not found: {checkpoint}")
        # guide_every, guide_phase: the goal feature's route search rate; gnn_layers: torch or numpy
        # (LearnedPolicy says more of both).
        self.policy = LearnedPolicy(
            checkpoint,
            goal_source=goal_source,
            guide_every=guide_every,
            guide_phase=guide_phase,
            gnn_layers=gnn_layers,
            # narrow_passages: the goal feature's guide falls back on the corridor's bare clearance
            # (DirectPlanner says how); otherwise the checkpoint's own setting.
            guide_narrow_m=narrow_ladder(corridor) if narrow_passages else None,
        )
        mismatched = drone_mismatch(self.policy.config, config)
        if mismatched:
            raise ValueError(
                f"checkpoint {checkpoint} was trained for another drone: " + "; ".join(mismatched)
            )
        self.config = config
        # False: project onto the limits only, ignoring the learned row g^T q <= 0 (a diagnostic: does
        # the row help or hurt this checkpoint?). The network still computes g.
        self.constraint_row = constraint_row
        # The geometric safety layer (agent/corridor.py): every free control point kept inside the
        # convex free region of this tick's scan. None: the paper's projection alone.
        self.corridor = corridor
        # qp: the solver of eq. (1), "proxqp" or "daqp" (agent/projection_daqp.py: the same problem,
        # a fraction of the CPU).
        self.projector = make_projector(qp, config.spline, config.limits, warm_start=warm_start)

    @property
    def message_shape(self) -> tuple[int, int]:
        return self.policy.message_shape

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference:
        out = self.policy.plan(
            scan.points,
            scan.velocity,
            scan.acceleration,
            scan.quaternion,
            scan.goal - scan.position,
            neighbours,
        )
        return Inference(q_star=out.q_star, g=out.g, outgoing=out.outgoing, timings=dict(out.timings))

    def project(self, scan: ScanInput, inference: Inference) -> Plan:
        start, started_cpu = time.perf_counter(), time.thread_time()
        g = inference.g if self.constraint_row else None
        corridor = (
            None
            if self.corridor is None
            else route_corridor(scan.points, self.corridor, self.policy.guide, scan.goal - scan.position)
        )
        corridor_cpu = time.thread_time()
        projection = self.projector.project(inference.q_star, scan.velocity, scan.acceleration, g, corridor)
        timings = dict(
            inference.timings,
            qp=(time.perf_counter() - start) * 1e3,
            cpu_corridor=(corridor_cpu - started_cpu) * 1e3,
            cpu_qp=(time.thread_time() - corridor_cpu) * 1e3,
        )
        return Plan(projection.q, projection.status, timings)
