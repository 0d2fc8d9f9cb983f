"""Reference trajectories and plans for measuring the Crazyflie mode's tracking (tests and
`launch/bench.py --only tracking`): an analytic figure-eight flown by the controller alone, and B-spline
plans that start from the drone's measured state, as a planner's do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from comms.trajectory import N_CONTROL_POINTS, BSpline
from world.controller import LeeController, Reference
from world.model import build_model
from world.scenarios import expand, parse_scenario


@dataclass(frozen=True)
class FigureEight:
    """x = cx + a sin(w t), y = cy + (b / 2) sin(2 w t), z = cz: a figure-eight `a` x `b` wide whose mean
    speed over a loop is `mean_speed` (m/s). Derivatives are analytic."""

    a: float = 1.0
    b: float = 1.0
    mean_speed: float = 0.76
    center: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not (self.a > 0 and self.b > 0 and self.mean_speed > 0):
            raise ValueError(
                f"figure-eight needs a, b, mean_speed > 0, got {self.a}, {self.b}, {self.mean_speed}"
            )

    @property
    def omega(self) -> float:
        """Angular rate (rad/s) that gives the mean speed: loop length / period = mean speed."""
        s = np.linspace(0.0, 2 * math.pi, 4001)
        speed = np.hypot(self.a * np.cos(s), self.b * np.cos(2 * s))  # |dp/ds|
        length = float(np.trapezoid(speed, s))
        return 2 * math.pi * self.mean_speed / length

    @property
    def period(self) -> float:
        return 2 * math.pi / self.omega

    def derivatives(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration, jerk (T, 3) at times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w, a, b = self.omega, self.a, self.b / 2
        out = []
        for k in range(4):
            # d^k/dt^k sin(w t) = w^k sin(w t + k pi / 2)
            x = a * w**k * np.sin(w * t + k * math.pi / 2)
            y = b * (2 * w) ** k * np.sin(2 * w * t + k * math.pi / 2)
            z = np.zeros_like(t)
            p = np.stack([x, y, z], axis=1)
            if k == 0:
                p = p + np.asarray(self.center)
            out.append(p)
        return out[0], out[1], out[2], out[3]


def fit_plan(
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    target: np.ndarray,
    horizon: float,
) -> np.ndarray:
    """Control points (10, 3) of the B-spline over [0, horizon] that starts exactly at the given state
    (position, velocity, acceleration) and is otherwise the least-squares fit to `target` (T, 3), sampled
    at T uniform times over [0, horizon]: a planner's commit, without obstacles."""
    spline = BSpline(horizon)
    target = np.asarray(target, dtype=float)
    times = np.linspace(0.0, horizon, len(target))
    unit = np.eye(N_CONTROL_POINTS)
    basis = np.stack(  # (T, 10): each control point's basis function at the sample times
        [
            spline.evaluate(np.repeat(unit[:, j : j + 1], 3, axis=1), times)[:, 0]
            for j in range(N_CONTROL_POINTS)
        ],
        axis=1,
    )
    ic = spline.initial_condition_rows()  # (3, 10)
    # Equality-constrained least squares through its KKT system, all three axes at once.
    kkt = np.block([[2 * basis.T @ basis, ic.T], [ic, np.zeros((3, 3))]])
    rhs = np.vstack([2 * basis.T @ target, np.stack([position, velocity, acceleration])])
    return np.linalg.solve(kkt, rhs)[:N_CONTROL_POINTS]


def straight_plan_target(
    position: np.ndarray, goal: np.ndarray, speed: float, horizon: float, n: int = 61
) -> np.ndarray:
    """Samples (n, 3) over [0, horizon] of flight from `position` straight at `goal` at `speed`, stopping
    on the goal: what a planner in free space aims for."""
    delta = np.asarray(goal, dtype=float) - np.asarray(position, dtype=float)
    dist = float(np.linalg.norm(delta))
    direction = np.zeros(3) if dist < 1e-9 else delta / dist
    s = np.minimum(np.linspace(0.0, horizon, n) * speed, dist)
    return np.asarray(position, dtype=float) + s[:, None] * direction


def crazyflie_scenario(
    endpoints: list[tuple[list[float], list[float]]], timeout_s: float = 60.0, **overrides: object
) -> dict:
    """A plain Crazyflie scenario dict (no obstacles, explicit drones) in the paper's Crazyflie limits."""
    d: dict = {
        "name": "crazyflie-tracking",
        "seed": 0,
        "dynamics": "crazyflie",
        "physics_dt": 0.002,
        "limits": {"v_max": [1.0, 1.0, 1.0], "a_max": [2.0, 2.0, 2.0], "radius": 0.1, "horizon": 3.0},
        "sensing": {"range": 4.0, "rate_hz": 15, "max_points": 1500},
        "timeout_s": timeout_s,
        "world": {"generator": "none"},
        "agents": {
            "placement": "explicit",
            "goal_tolerance": 0.2,
            "explicit": [{"start": list(s), "goal": list(g)} for s, g in endpoints],
        },
    }
    d.update(overrides)
    return d


def fly_reference(
    reference: FigureEight, duration: float, controller: LeeController | None = None, dt: float = 0.002
) -> dict[str, float]:
    """Fly one Crazyflie (the world's model: physical actuators, RK4, air) with the controller alone on
    the analytic `reference` for `duration` s at `dt`, starting on its position and velocity. Returns
    the position error RMS and max (m), the max rotor force (N) and the saturated share of steps."""
    p0, v0, _, _ = reference.derivatives(np.array([0.0]))
    expanded = expand(parse_scenario(crazyflie_scenario([(list(p0[0]), list(p0[0]))], physics_dt=dt)))
    model, idx = build_model(expanded)
    data = mujoco.MjData(model)
    q, v = int(idx.drone_qpos[0]), int(idx.drone_qvel[0])
    data.qpos[q : q + 3] = p0[0]
    data.qvel[v : v + 3] = v0[0]  # start on the reference's velocity: the error is the steady tracking
    ctrl = controller or LeeController()
    acts = idx.drone_actuators[0]
    steps = int(round(duration / dt))
    times = np.arange(steps) * dt
    ps, vs, acs, js = reference.derivatives(times)
    errors = np.empty(steps)
    f_max, saturated = 0.0, 0
    zero = np.zeros(1)
    for k in range(steps):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, data.qpos[q + 3 : q + 7])
        ref = Reference(ps[k : k + 1], vs[k : k + 1], acs[k : k + 1], js[k : k + 1], zero, zero)
        cmd = ctrl.compute(
            data.qpos[None, q : q + 3],
            data.qvel[None, v : v + 3],
            rot.reshape(1, 3, 3),
            data.qvel[None, v + 3 : v + 6],
            ref,
        )
        errors[k] = float(np.linalg.norm(cmd.position_error[0]))
        f_max = max(f_max, float(cmd.forces.max()))
        saturated += int(cmd.saturated[0])
        data.ctrl[acts] = cmd.wrench[0]
        mujoco.mj_step(model, data)
    return {
        "rms_m": float(np.sqrt(np.mean(errors**2))),
        "max_m": float(errors.max()),
        "mean_m": float(errors.mean()),
        "max_rotor_force_n": f_max,
        "saturated_share": saturated / steps,
    }
