"""What every planner takes and returns, and the drone configuration they share.

A planner sees only what the drone could sense or receive: its scan, its own state and goal, and
its neighbours' encoded messages. It returns an ego-frame trajectory and, for the learned planner,
the messages to send on swarm/<id>/layer<k>.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from agent.projection import Limits
from comms.messages import WIRE_QUANTUM_M, PlanStatus
from comms.scenario_schema import Scenario
from comms.trajectory import BSpline, control_points_from_q


@dataclass(frozen=True)
class DroneConfig:
    """One drone's planning parameters (from the scenario's limits and sensing sections)."""

    limits: Limits
    horizon: float  # s, t_f
    sensing_range: float  # m, R (also the communication radius)
    radius: float  # m, d

    @property
    def spline(self) -> BSpline:
        return BSpline(self.horizon)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> DroneConfig:
        """The drone's own parameters from a loaded scenario (comms/scenario_files.py `load_scenario`): its
        limits and sensing range only (the obstacles are the world's business)."""
        lim = scenario.limits
        return cls(Limits(lim.v_max, lim.a_max), lim.horizon, scenario.sensing.range, lim.radius)


@dataclass(frozen=True)
class ScanInput:
    """One swarm/<id>/scan message, as the planner sees it (world frame, SI units)."""

    tick: int
    t: float
    points: np.ndarray  # (m, 3) offsets from the drone
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    quaternion: np.ndarray  # (w, x, y, z)
    goal: np.ndarray

    @classmethod
    def from_message(cls, msg: Mapping) -> ScanInput:
        return cls(**{name: msg[name] for name in cls.__dataclass_fields__})


@dataclass(frozen=True)
class Inference:
    """The first stage of a plan: the guess q* (ego frame), the learned row g (or None) and the
    messages for the neighbours, available before the QP runs."""

    q_star: np.ndarray
    g: np.ndarray | None = None
    outgoing: np.ndarray | None = None  # (L, G) float32; None for planners that send nothing
    timings: dict[str, float] = field(default_factory=dict)  # ms


@dataclass(frozen=True)
class Plan:
    q: np.ndarray  # (30,) axis-major, ego frame
    status: PlanStatus
    timings: dict[str, float] = field(default_factory=dict)  # ms
    # When set, what to publish instead of (scan time, q + position, horizon): the expert keeping
    # its previous plan re-publishes it unchanged (PlanStatus.PREVIOUS).
    t0: float | None = None
    control_points_world: np.ndarray | None = None  # (10, 3)
    duration: float | None = None


def wire_commit(plan: Plan, scan: ScanInput, horizon: float) -> tuple[float, np.ndarray, float]:
    """(t0, world control points (10, 3), duration) an agent sends for `plan`: the plan's own
    world-frame trajectory when it carries one (the expert's ExpertPlan, e.g. a kept previous plan),
    else the ego-frame q shifted to the drone's position, from now; the control points rounded to the
    wire's quantum, so the runtime, the in-process harness and a replay commit the same numbers."""
    if plan.control_points_world is not None:
        t0, duration = float(plan.t0), float(plan.duration)
        cp = np.asarray(plan.control_points_world, float)
    else:
        t0, duration = float(scan.t), float(horizon)
        cp = control_points_from_q(plan.q) + scan.position[None, :]
    return t0, np.round(cp / WIRE_QUANTUM_M) * WIRE_QUANTUM_M, duration


class Planner(Protocol):
    """Two stages so that the node can send the layer messages before the QP runs."""

    name: str
    uses_layers: bool  # does it exchange swarm/<id>/layer<k> messages?
    # Does it read the world's exact obstacles and the other drones' committed trajectories
    # (observe_obstacles, observe_trajectory: the expert's privileged feed)?
    privileged: bool
    reads_scan: bool  # does it need the LiDAR's points? (False: the world may skip casting them)

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference: ...

    def project(self, scan: ScanInput, inference: Inference) -> Plan: ...


def local_goal(goal_rel: np.ndarray, sensing_range: float) -> np.ndarray:
    """The goal relative to the drone, projected onto the sensing sphere when farther than R."""
    goal_rel = np.asarray(goal_rel, dtype=float)
    distance = float(np.linalg.norm(goal_rel))
    return goal_rel if distance <= sensing_range else goal_rel * (sensing_range / distance)
