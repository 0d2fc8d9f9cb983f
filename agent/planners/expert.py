"""The `expert` planner: the privileged MADER-style baseline and data source (agent/expert/) behind the
Planner protocol. Privileged: it reads the world's exact obstacles (`observe_obstacles`) and the other
drones' committed trajectories (`observe_trajectory`), never the LiDAR points.

`infer` optimises against what it knows then; `project` is MADER's check-recheck: the candidate is
checked against every trajectory received since `infer` began (and again if more arrived during the
check); on a conflict, or when nothing feasible was found, it keeps the previously committed plan
(status PREVIOUS), which must be re-published unchanged: `ExpertPlan` carries it in world frame.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from agent.expert.config import SCAN_SCOPES, ExpertConfig
from agent.expert.core import SEPARATION_TOL, Expert, Replan, Trajectory
from agent.expert.guidance import Guidance, select_obstacles, static_within
from agent.expert.search import pinned_points
from agent.planners.base import DroneConfig, Inference, Plan, ScanInput
from agent.projection import Projector
from agent.scan_guide import guide_for
from comms.messages import PlanStatus
from comms.trajectory import N_CONTROL_POINTS, BSpline, control_points_from_q, q_from_control_points


@dataclass(frozen=True)
class ExpertPlan(Plan):
    """A Plan whose `t0`, `control_points_world` and `duration` (fields of Plan) are always set: what to
    publish, world frame. For OK / BRAKING they equal (scan.t, q + position, horizon); for PREVIOUS they
    are the previous commit, unchanged, and `q` is only its remainder re-fitted from the current state
    (an approximation, for consumers that can only take an ego-frame q)."""


class ExpertPlanner:
    name = "expert"
    uses_layers = False
    privileged = True

    def __init__(
        self,
        config: DroneConfig,
        agent_id: int = 0,
        budget_s: float | None = None,
        expert_config: ExpertConfig | None = None,
    ) -> None:
        self.config = config
        self.agent_id = int(agent_id)
        self.budget_s = budget_s
        self.expert = Expert(config, expert_config)
        self._projector = Projector(config.spline, config.limits)
        self._lock = threading.Lock()
        self._obstacles: dict | None = None
        self._trajectories: dict[int, Trajectory] = {}
        self._received: set[int] = set()  # senders heard from since the last infer began
        self._pending: tuple[int, Replan] | None = None  # (scan tick, replan) from the last infer
        self.previous: Trajectory | None = None  # the last trajectory this planner committed
        self.last_stats: dict[str, float] = {}
        self._guidance: Guidance | None = None
        self._guided_by: tuple[int, ...] | None = None  # "sensed" scope: the obstacles the guide holds
        self.guidance_builds = 0
        self._anchor: tuple[float, np.ndarray] | None = None  # (t, position) of the stuck detector
        # "scan" / "scan_memory" scope: the learner's own guide on the drone's scan, so the labels
        # head where the learned planner's goal feature points (PolicyConfig.goal_source).
        scope = self.expert.config.guidance_scope
        self._scan_guide = guide_for(
            SCAN_SCOPES.get(scope, "scan_guide"),
            config.sensing_range,
            narrow_clearances_m=self.expert.config.scan_guide_narrow_m,
        )
        self.stuck_events = 0
        self._basis = _basis_matrix(config.spline, np.linspace(0.0, config.horizon, 21))

    @property
    def reads_scan(self) -> bool:
        """Does it need the LiDAR's points (a scan guidance scope)? Else they go unread."""
        c = self.expert.config
        return c.guidance and c.guidance_scope in SCAN_SCOPES

    # --- what the drone receives -------------------------------------------------------------

    def observe_obstacles(self, msg: Mapping) -> None:
        """The privileged `obstacles` message (exact shapes and motion)."""
        with self._lock:
            self._obstacles = dict(msg)

    def observe_trajectory(self, sender: int, msg: Mapping) -> None:
        """Another drone's committed trajectory (a decoded `traj` message); its own is ignored."""
        if int(sender) == self.agent_id:
            return
        traj = Trajectory(float(msg["t0"]), np.array(msg["control_points"], float), float(msg["duration"]))
        with self._lock:
            old = self._trajectories.get(int(sender))
            if old is not None and traj.t0 < old.t0:
                return  # an older plan arriving late changes nothing (the world refuses it too)
            self._trajectories[int(sender)] = traj
            self._received.add(int(sender))

    # --- the two stages ----------------------------------------------------------------------

    def infer(self, scan: ScanInput, neighbours: Mapping[int, np.ndarray]) -> Inference:
        start = time.perf_counter()
        with self._lock:
            obstacles = self._obstacles
            others = dict(self._trajectories)
            self._received = set()
        target = self._target(scan, obstacles)
        replan = self.expert.plan(
            scan.t,
            scan.position,
            scan.velocity,
            scan.acceleration,
            target,
            obstacles,
            others,
            self.budget_s,
        )
        self._pending = (scan.tick, replan)
        q_star = q_from_control_points(replan.cp) if replan.cp is not None else np.zeros(3 * N_CONTROL_POINTS)
        return Inference(q_star=q_star, timings={"expert": (time.perf_counter() - start) * 1e3})

    def project(self, scan: ScanInput, inference: Inference) -> ExpertPlan:
        start = time.perf_counter()
        pending, self._pending = self._pending, None
        replan = pending[1] if pending is not None and pending[0] == scan.tick else None
        stats = dict(replan.stats) if replan is not None else {}
        status = PlanStatus.OK
        if replan is None or replan.cp is None:
            status = PlanStatus.PREVIOUS
        else:
            cp_world = replan.cp + scan.position[None, :]
            checked: set[int] = set()
            # Check, then recheck while trajectories keep arriving during the check.
            while True:
                with self._lock:
                    new = self._received - checked
                    fresh = {s: self._trajectories[s] for s in new}
                if not fresh:
                    break
                checked |= new
                if self.expert.conflicts(cp_world, scan.t, fresh):
                    stats["check_failed"] = 1.0
                    status = PlanStatus.PREVIOUS
                    break
        if status is PlanStatus.OK:
            plan = self._commit(scan, replan.cp, PlanStatus.OK)
        elif self.previous is not None:
            plan = self._keep_previous(scan)
        else:
            # Nothing committed yet: the closest limit-feasible trajectory to hovering here.
            projection = self._projector.project(
                np.zeros(3 * N_CONTROL_POINTS), scan.velocity, scan.acceleration
            )
            cp = control_points_from_q(projection.q)
            plan = self._commit(scan, cp, PlanStatus.BRAKING)
        stats["check_ms"] = (time.perf_counter() - start) * 1e3
        self.last_stats = stats
        return ExpertPlan(
            plan.q,
            plan.status,
            {**inference.timings, "check": stats["check_ms"]},
            plan.t0,
            plan.control_points_world,
            plan.duration,
        )

    def clear_of(
        self, scan: ScanInput, cp_ego: np.ndarray, obstacle_margin_m: float, segments: int | None = None
    ) -> bool:
        """Is the trajectory cp_ego (10, 3) from `scan`'s state provably at least `obstacle_margin_m`
        from every obstacle and 2d from every other drone's committed trajectory, over its first
        `segments` segments (all when None)? The expert's own hull test (DAgger's take-over check)."""
        with self._lock:
            obstacles, others = self._obstacles, dict(self._trajectories)
        ex = self.expert
        hulls = ex.hulls(scan.t, obstacles, others, ex.agent_margin, obstacle_margin_m)
        near = hulls.within(scan.position, ex.reach)
        if near.size == 0:
            return True
        _, gap = ex.separated(np.asarray(cp_ego, float), scan.position, near)
        return bool((gap[:, :segments] >= -SEPARATION_TOL).all())

    def adopt(self, scan: ScanInput, cp_world: np.ndarray) -> None:
        """Record that the drone committed cp_world (10, 3) from now instead of this planner's plan (the
        learner flew, in DAgger): a later PREVIOUS must keep what was really committed."""
        self.previous = Trajectory(float(scan.t), np.asarray(cp_world, float).copy(), self.config.horizon)

    # --- internals -----------------------------------------------------------------------------

    def _target(self, scan: ScanInput, obstacles: dict | None) -> np.ndarray:
        """Where to head: the guidance's point R ahead on the path around the static obstacles, else
        the goal itself. Scope "global": one grid of every static obstacle per goal. Scope "sensed":
        a grid of the static obstacles within R (+ a little) of the drone, rebuilt when that set
        changes (so it forgets routes it blocked: nearly memoryless, like the learner)."""
        c = self.expert.config
        if c.guidance and c.guidance_scope in SCAN_SCOPES:
            return scan.position + self._scan_guide.aim(scan.points, scan.goal - scan.position)
        if not c.guidance or obstacles is None:
            return scan.goal
        goal = np.asarray(scan.goal, float)
        padding, subset = 6.0, None
        if c.guidance_scope == "sensed":
            near = static_within(obstacles, scan.position, self.config.sensing_range + c.sensed_extra_m)
            subset, padding = tuple(int(j) for j in near), c.sensed_padding_m
        stale = self._guidance is None or not np.array_equal(self._guidance.goal, goal)
        if stale or subset != self._guided_by:
            source = obstacles if subset is None else select_obstacles(obstacles, np.asarray(subset, int))
            for resolution in (c.guidance_resolution_m, c.guidance_fine_resolution_m):
                self._guidance = Guidance(
                    source,
                    scan.position,
                    goal,
                    clearance=c.guidance_clearance_d * self.config.radius,
                    resolution=resolution,
                    padding=padding,
                )
                if self._guidance.reaches_goal(scan.position) or resolution <= c.guidance_fine_resolution_m:
                    break
            self._guided_by = subset
            self.guidance_builds += 1
        self._check_stuck(scan)
        return self._guidance.local_goal(scan.position, self.config.sensing_range)

    def _check_stuck(self, scan: ScanInput) -> None:
        """Sim time, so runs stay deterministic: block the guide's route when the drone makes no headway."""
        c = self.expert.config
        position = np.asarray(scan.position, float)
        if self._anchor is None or np.linalg.norm(position - self._anchor[1]) > c.stuck_distance_m:
            self._anchor = (float(scan.t), position.copy())
            return
        if scan.t - self._anchor[0] >= c.stuck_window_s and self._guidance is not None:
            self.stuck_events += 1
            self._guidance.block_route(position)
            self._anchor = (float(scan.t), position.copy())

    def _commit(self, scan: ScanInput, cp_ego: np.ndarray, status: PlanStatus) -> ExpertPlan:
        cp_world = np.asarray(cp_ego, float) + scan.position[None, :]
        self.previous = Trajectory(float(scan.t), cp_world, self.config.horizon)
        return ExpertPlan(
            q_from_control_points(cp_ego), status, {}, float(scan.t), cp_world, self.config.horizon
        )

    def _keep_previous(self, scan: ScanInput) -> ExpertPlan:
        prev = self.previous
        assert prev is not None
        q = self._refit(prev, scan)
        return ExpertPlan(q, PlanStatus.PREVIOUS, {}, prev.t0, prev.control_points.copy(), prev.duration)

    def _refit(self, prev: Trajectory, scan: ScanInput) -> np.ndarray:
        """The previous plan's remainder as an ego-frame spline from now: least squares on positions,
        the first three control points pinned to the current state (exact initial conditions)."""
        spline = self.config.spline
        tau = scan.t - prev.t0 + np.linspace(0.0, self.config.horizon, self._basis.shape[0])
        target = _held_positions(prev, tau) - scan.position[None, :]
        pins = pinned_points(spline, scan.velocity, scan.acceleration)
        rhs = target - self._basis[:, :3] @ pins
        free, *_ = np.linalg.lstsq(self._basis[:, 3:], rhs, rcond=None)
        return q_from_control_points(np.vstack([pins, free]))


def _held_positions(traj: Trajectory, tau: np.ndarray) -> np.ndarray:
    p = BSpline(traj.duration).evaluate(traj.control_points, tau)
    p[tau > traj.duration] = traj.control_points[-1]
    return p


def _basis_matrix(spline: BSpline, times: np.ndarray) -> np.ndarray:
    """(T, n) B-spline basis values at `times` (evaluate on unit control points, one axis)."""
    eye = np.eye(spline.n_control)
    return np.stack(
        [
            spline.evaluate(np.repeat(eye[:, i : i + 1], 3, axis=1), times)[:, 0]
            for i in range(spline.n_control)
        ],
        axis=1,
    )
