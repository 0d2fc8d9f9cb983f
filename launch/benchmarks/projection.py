"""Benchmark of the QP projection (agent/projection.py) against OSQP on the same problems.

The problems are those an agent solves in flight: a drone replanning at 15 Hz toward goals that
change every few seconds, each new problem starting from the previous plan's state 1/15 s in. Both
solvers are warm-started the way they would be in the agent; both run on one thread.
"""

from __future__ import annotations

import time

import numpy as np
import osqp
from scipy import sparse

from agent.projection import Limits, Projector, qp_constraints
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


def _time_projector(
    sequence: list, spline: BSpline, limits: Limits
) -> tuple[np.ndarray, list[np.ndarray], dict]:
    projector = Projector(spline, limits)
    times, solutions, statuses = [], [], {}
    for q_star, v0, a0 in sequence:
        start = time.perf_counter()
        result = projector.project(q_star, v0, a0)
        times.append(time.perf_counter() - start)
        solutions.append(result.q)
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
    return np.array(times), solutions, statuses


def _time_osqp(
    sequence: list, spline: BSpline, limits: Limits
) -> tuple[np.ndarray, list[np.ndarray | None], int]:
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
    times, solutions, unsolved = [], [], 0
    for q_star, v0, a0 in sequence:
        b = np.stack([np.zeros(3), v0, a0], axis=1).reshape(-1)
        lower[:n_eq], upper[:n_eq] = b, b
        start = time.perf_counter()
        solver.update(q=-q_star, l=lower, u=upper)
        result = solver.solve(raise_error=False)
        times.append(time.perf_counter() - start)
        solved = result.info.status == "solved"
        unsolved += not solved
        solutions.append(result.x.copy() if solved else None)
    return np.array(times), solutions, unsolved


def bench_projection(n: int = 1500) -> dict:
    """Warm projection latency (us) on flight-like sequences, ProxQP (ours) vs OSQP, same run."""
    spline, limits = BSpline(1.0), Limits([3.5] * 3, [20.0, 20.0, 9.6])
    out = {}
    for label, distance in (("cruise", 2.0), ("saturated", 4.0)):
        sequence = flight_sequence(n, distance)
        ours, our_q, statuses = _time_projector(sequence, spline, limits)
        theirs, their_q, unsolved = _time_osqp(sequence, spline, limits)
        # Largest control-point difference (m) where both solved: the two agree on the optimum.
        gap = max(
            (float(np.abs(a - b).max()) for a, b in zip(our_q, their_q, strict=True) if b is not None),
            default=float("nan"),
        )
        out[label] = {
            "proxqp_us": {"p50": float(np.median(ours) * 1e6), "p99": float(np.percentile(ours, 99) * 1e6)},
            "osqp_us": {"p50": float(np.median(theirs) * 1e6), "p99": float(np.percentile(theirs, 99) * 1e6)},
            "speedup_p50": float(np.median(theirs) / np.median(ours)),
            "proxqp_statuses": statuses,
            "osqp_unsolved": int(unsolved),
            "max_solution_gap": gap,
            "problems": n,
            "goal_distance_m": distance,
        }
    return out
