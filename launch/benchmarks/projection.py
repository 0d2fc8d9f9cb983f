"""Benchmark of the QP projection (agent/projection.py) against OSQP and DAQP on the same problems.

The problems are those an agent solves in flight: a drone replanning at 15 Hz toward goals that
change every few seconds, each new problem starting from the previous plan's state 1/15 s in (the
limits only: no corridor, no learned row). Every solver is warm-started the way it would be in the
agent (DAQP keeps nothing between calls); all run on one thread, in the same loop, their order
rotating problem by problem. ProxQP runs twice: with the settings sim time uses and with
`tuned=True`, the settings real time gives it (agent/projection_daqp.py make_projector).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import osqp
from scipy import sparse

from agent.projection import Limits, Projector, qp_constraints
from agent.projection_daqp import DAQPProjector
from comms.messages import PlanStatus
from comms.trajectory import BSpline, control_points_from_q, q_from_control_points

REPLAN_DT = 1.0 / 15.0


def flight_sequence(
    n: int, goal_distance: float, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(q*, v0, a0) triples of a drone flying its own projected plans toward changing goals."""
    spline = BSpline(1.0)
    projector = Projector(spline, Limits([3.5] * 3, [20.0, 20.0, 9.6]))
    rng = np.random.default_rng(seed)
    v0, a0 = np.zeros(3), np.zeros(3)
    ramp = np.linspace(0.0, 1.0, 10)[:, None]
    out = []
    for i in range(n):
        if i % 45 == 0:  # a new goal every 3 s
            goal = rng.normal(size=3)
            goal *= goal_distance / np.linalg.norm(goal)
        q_star = q_from_control_points(ramp * goal[None, :]) + rng.normal(0, 0.05, 30)
        out.append((q_star, v0, a0))
        cp = control_points_from_q(projector.project(q_star, v0, a0).q)
        v0, a0 = spline.evaluate(cp, REPLAN_DT, 1)[0], spline.evaluate(cp, REPLAN_DT, 2)[0]
    return out


Step = Callable[[np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]


def _projector_step(projector: Projector, statuses: dict) -> Step:
    def step(q_star: np.ndarray, v0: np.ndarray, a0: np.ndarray) -> np.ndarray | None:
        """The solution if OK (None otherwise); `statuses` counts every status."""
        result = projector.project(q_star, v0, a0)
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
        return result.q if result.status is PlanStatus.OK else None

    return step


def _osqp_step(spline: BSpline, limits: Limits) -> Step:
    base = qp_constraints(spline, limits, np.zeros(3), np.zeros(3))
    n_eq = base.A.shape[0]
    matrix = sparse.csc_matrix(np.vstack([base.A, base.C]))
    lower = np.concatenate([base.b, base.l])
    upper = np.concatenate([base.b, base.u])
    solver = osqp.OSQP()
    solver.setup(
        P=sparse.eye(30, format="csc"),
        q=np.zeros(30),
        A=matrix,
        l=lower,
        u=upper,
        eps_abs=1e-6,
        eps_rel=0.0,
        warm_starting=True,
        polishing=False,
        verbose=False,
    )

    def step(q_star: np.ndarray, v0: np.ndarray, a0: np.ndarray) -> np.ndarray | None:
        b = np.stack([np.zeros(3), v0, a0], axis=1).reshape(-1)
        lower[:n_eq], upper[:n_eq] = b, b
        solver.update(q=-q_star, l=lower, u=upper)
        result = solver.solve(raise_error=False)
        return result.x.copy() if result.info.status == "solved" else None

    return step


def _percentiles(t: list[float]) -> dict:
    return {"p50": float(np.median(t) * 1e6), "p99": float(np.percentile(t, 99) * 1e6)}


def bench_projection(n: int = 1500) -> dict:
    """Warm projection latency (us) on flight-like sequences: ProxQP (sim-time settings; tuned, as in
    real time), DAQP and OSQP in the same run."""
    spline, limits = BSpline(1.0), Limits([3.5] * 3, [20.0, 20.0, 9.6])
    out = {}
    for label, distance in (("cruise", 2.0), ("saturated", 4.0)):
        sequence = flight_sequence(n, distance)
        statuses: dict[str, dict] = {"proxqp": {}, "proxqp_tuned": {}, "daqp": {}}
        steps = {
            "proxqp": _projector_step(Projector(spline, limits), statuses["proxqp"]),
            "proxqp_tuned": _projector_step(Projector(spline, limits, tuned=True), statuses["proxqp_tuned"]),
            "daqp": _projector_step(DAQPProjector(spline, limits), statuses["daqp"]),
            "osqp": _osqp_step(spline, limits),
        }
        names = list(steps)
        times: dict[str, list[float]] = {name: [] for name in names}
        solutions: dict[str, list] = {name: [] for name in names}
        for k, (q_star, v0, a0) in enumerate(sequence):
            shift = k % len(names)
            for name in names[shift:] + names[:shift]:
                start = time.perf_counter()
                q = steps[name](q_star, v0, a0)
                times[name].append(time.perf_counter() - start)
                solutions[name].append(q)
        # Largest control-point difference (m) from DAQP's exact optimum where both solved (OK).
        gap = {
            name: max(
                (
                    float(np.abs(a - b).max())
                    for a, b in zip(solutions[name], solutions["daqp"], strict=True)
                    if a is not None and b is not None
                ),
                default=float("nan"),
            )
            for name in names
            if name != "daqp"
        }
        out[label] = {
            **{f"{name}_us": _percentiles(times[name]) for name in names},
            "speedup_p50": float(np.median(times["osqp"]) / np.median(times["proxqp"])),
            "tuned_over_proxqp_p50": float(np.median(times["proxqp_tuned"]) / np.median(times["proxqp"])),
            "proxqp_tuned_over_daqp_p50": float(np.median(times["proxqp_tuned"]) / np.median(times["daqp"])),
            "proxqp_statuses": statuses["proxqp"],
            "proxqp_tuned_statuses": statuses["proxqp_tuned"],
            "daqp_statuses": statuses["daqp"],
            "osqp_unsolved": sum(q is None for q in solutions["osqp"]),
            "max_solution_gap_from_daqp": gap,
            "problems": n,
            "goal_distance_m": distance,
        }
    return out
