"""One replan of the MADER-style expert, world frame, no messaging: grown hulls of the obstacles and
of the other drones' committed trajectories over the segment intervals, the sampling search, then
MADER's alternation of separating planes and QP within a time budget; and the check of a candidate
against newly received trajectories (the check of check-recheck). agent/planners/expert.py adapts it
to the Planner protocol.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from agent.expert.config import ExpertConfig, default_config
from agent.expert.hulls import (
    HullSet,
    agent_hulls,
    nearest_points,
    obstacle_hulls,
    segment_planes,
    segment_times,
)
from agent.expert.qp import PlaneQP, PlaneRows
from agent.expert.search import jerk_hessian, minvo_world_vertices, sample_search
from agent.planners.base import DroneConfig, local_goal

# Accepted plane violation (m): the QP's tolerance, far inside the 2d margins.
SEPARATION_TOL = 2e-3


@dataclass(frozen=True)
class Trajectory:
    """A committed trajectory: clamped cubic B-spline, world-frame control points (10, 3), flown from
    absolute time t0 over `duration` s and held at its end point afterwards (the world's rule)."""

    t0: float
    control_points: np.ndarray
    duration: float


@dataclass
class Replan:
    """What one replan produced: control points (10, 3) ego frame, or None when nothing feasible was
    found; `stage` says which stage gave it ('qp' or 'search'); `stats` counts and timings (ms)."""

    cp: np.ndarray | None
    stage: str
    stats: dict[str, float] = field(default_factory=dict)


class Expert:
    def __init__(self, drone: DroneConfig, config: ExpertConfig | None = None) -> None:
        self.drone = drone
        self.config = config or default_config()
        self.spline = drone.spline
        self.qp = PlaneQP(self.spline, drone.limits, self.config)
        self._jerk = jerk_hessian(self.spline)
        d = drone.radius
        self.obstacle_margin = self.config.obstacle_margin_d * d
        self.agent_margin = self.config.agent_margin_d * d
        # The farthest any trajectory within the velocity limits can go, plus its MINVO hull's bulge.
        self.reach = float(np.linalg.norm(drone.limits.v_max)) * drone.horizon + 0.5

    def cost(self, cp: np.ndarray, goal_local: np.ndarray) -> float:
        c = self.config
        jerk = float(np.einsum("ia,ij,ja->", cp, self._jerk, cp))
        return c.jerk_weight * jerk + c.goal_weight * float(np.sum((cp[-1] - goal_local) ** 2))

    def hulls(
        self,
        t_now: float,
        obstacles: dict | None,
        others: dict[int, Trajectory],
        agent_margin: float,
        obstacle_margin: float | None = None,
    ) -> HullSet:
        """Grown hulls over the segment intervals from t_now of the obstacles (margin default: the
        configured one) and of the other drones' trajectories."""
        times = segment_times(t_now, self.spline)
        margin = self.obstacle_margin if obstacle_margin is None else obstacle_margin
        sets = []
        if obstacles is not None:
            sets.append(obstacle_hulls(obstacles, times, margin, self.config.obstacle_samples))
        trajs = {j: (tr.t0, tr.control_points, tr.duration) for j, tr in others.items()}
        sets.append(agent_hulls(trajs, times, agent_margin))
        if all(h.size == 0 for h in sets):
            return HullSet.empty(self.spline.n_segments)
        return HullSet.concatenate(sets)

    def separated(self, cp: np.ndarray, position: np.ndarray, hulls: HullSet) -> tuple[bool, np.ndarray]:
        """Is every segment of cp (ego) provably apart from every hull (axis test, then the LP)? Also
        returns the (K, S) gaps."""
        own = minvo_world_vertices(self.spline, cp, position)
        _, _, gap, _ = segment_planes(own, hulls)
        return bool((gap >= -SEPARATION_TOL).all()), gap

    def plan(
        self,
        t_now: float,
        position: np.ndarray,
        velocity: np.ndarray,
        acceleration: np.ndarray,
        goal: np.ndarray,
        obstacles: dict | None,
        others: dict[int, Trajectory],
        budget_s: float | None = None,
    ) -> Replan:
        start = time.perf_counter()
        c = self.config
        position = np.asarray(position, float)
        goal_local = local_goal(np.asarray(goal, float) - position, self.drone.sensing_range)
        stats: dict[str, float] = {}
        found = None
        levels = [
            (self.obstacle_margin, self.agent_margin + c.agent_plan_extra_m),
            (c.relaxed_obstacle_margin_d * self.drone.radius, self.agent_margin),
        ]
        for level, (obstacle_margin, agent_margin) in enumerate(levels):
            hulls = self.hulls(t_now, obstacles, others, agent_margin, obstacle_margin)
            near = self._relieve_first_segment(
                hulls.within(position, self.reach), position, obstacle_margin, agent_margin
            )
            found = sample_search(
                self.spline, self.drone.limits, c, position, velocity, acceleration, goal_local, near
            )
            stats.update(level=level, hulls=near.size, candidates=found.n_candidates, free=found.n_free)
            if found.cp is not None:
                break
        stats["search_ms"] = (time.perf_counter() - start) * 1e3
        assert found is not None
        if found.cp is None:
            return Replan(None, "search", stats)

        best, best_cost, stage = found.cp, self.cost(found.cp, goal_local), "search"
        current = found.cp
        qp_solves = lp_calls = 0
        for _ in range(c.alternations):
            if budget_s is not None and time.perf_counter() - start > budget_s:
                stats["budget_hit"] = 1.0
                break
            own = minvo_world_vertices(self.spline, current, position)
            normal, bound, gap, lp_used = segment_planes(own, near)
            lp_calls += int(lp_used.sum())
            if (gap < -SEPARATION_TOL).any():
                break  # the iterate itself is not provably apart: no valid planes to build on
            use = gap < c.plane_range_m
            k_idx, s_idx = np.nonzero(use)
            # Tighten by qp_clearance_m where the iterate has the room, so the QP stays feasible.
            tight = bound - np.minimum(c.qp_clearance_m, np.maximum(gap, 0.0))
            planes = PlaneRows(s_idx, normal[k_idx, s_idx], tight[k_idx, s_idx])
            cp = self.qp.solve(position, velocity, acceleration, goal_local, planes, c.limit_slack)
            qp_solves += 1
            if cp is None:
                break
            ok, _ = self.separated(cp, position, near)  # pairs left out of the QP may now be close
            if not ok:
                break
            cost = self.cost(cp, goal_local)
            if cost < best_cost:
                best, best_cost, stage = cp, cost, "qp"
            if np.abs(cp - current).max() < 1e-3:
                break
            current = cp
        stats.update(qp_solves=qp_solves, lp_calls=lp_calls, plan_ms=(time.perf_counter() - start) * 1e3)
        return Replan(best, stage, stats)

    def _relieve_first_segment(
        self, hulls: HullSet, position: np.ndarray, obstacle_margin: float, agent_margin: float
    ) -> HullSet:
        """Cap the first segment's grown radius at the current clearance minus the allowance (never below
        the floor): see ExpertConfig.first_segment_allowance_m."""
        if hulls.size == 0:
            return hulls
        c, d = self.config, self.drone.radius
        x = np.broadcast_to(position, (hulls.size, 3))
        near = nearest_points(x, hulls.points[:, 0], hulls.aabb)
        clearance = np.linalg.norm(near - x, axis=1)
        is_agent = np.array([label.startswith("agent:") for label in hulls.labels])
        cap = np.where(is_agent, agent_margin - (2.0 * d + 0.005), obstacle_margin - c.floor_margin_d * d)
        radius = hulls.radius.copy()
        floor = radius[:, 0] - np.maximum(cap, 0.0)
        radius[:, 0] = np.maximum(np.minimum(radius[:, 0], clearance - c.first_segment_allowance_m), floor)
        return HullSet(hulls.points, radius, hulls.aabb, hulls.labels)

    def conflicts(self, cp_world: np.ndarray, t0: float, others: dict[int, Trajectory]) -> list[int]:
        """The senders among `others` whose trajectory comes within the agent margin (exactly 2d, no
        planning extra) of the candidate (world-frame control points from t0), by the hull test."""
        if not others:
            return []
        position = np.asarray(cp_world, float)[0]
        hulls = self.hulls(t0, None, others, self.agent_margin)
        _, gap = self.separated(np.asarray(cp_world, float) - position, position, hulls)
        bad = (gap < -SEPARATION_TOL).any(axis=1)
        return [int(label.split(":")[1]) for label, b in zip(hulls.labels, bad, strict=True) if b]
