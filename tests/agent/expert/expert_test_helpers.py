"""Shared helpers for the expert's tests: the paper's kinematic drone, scans, obstacle messages, scenarios.
(A plain module with a unique name rather than conftest.py, as in tests/world.)"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linprog

from agent.planners.base import DroneConfig, ScanInput
from agent.projection import Limits
from comms.messages import MotionColumn, MotionKind, ObstacleShape
from comms.obstacle_geometry import motion_positions

# A scenario of the paper's kinematic drone without generated obstacles (explicit endpoints and obstacles).
BASE_SCENARIO = {
    "name": "unit-expert",
    "seed": 0,
    "dynamics": "kinematic",
    "limits": {"v_max": [3.5, 3.5, 3.5], "a_max": [20.0, 20.0, 9.6], "radius": 0.15, "horizon": 1.0},
    "sensing": {"range": 4.0, "rate_hz": 15, "max_points": 1500},
    "timeout_s": 10,
    "world": {"generator": "none"},
}


def scenario(endpoints, obstacles, **overrides):
    """The expanded BASE_SCENARIO with drones flying `endpoints` [(start, goal), ...] among `obstacles`."""
    from world.scenarios import expand, parse_scenario

    d = dict(
        BASE_SCENARIO,
        agents={"placement": "explicit", "explicit": [{"start": s, "goal": g} for s, g in endpoints]},
        obstacles=obstacles,
        **overrides,
    )
    return expand(parse_scenario(d))


DRONE = DroneConfig(limits=Limits([3.5] * 3, [20.0, 20.0, 9.6]), horizon=1.0, sensing_range=4.0, radius=0.15)


def scan_at(position, goal, velocity=(0.0, 0.0, 0.0), t: float = 0.0, tick: int = 0) -> ScanInput:
    return ScanInput(
        tick=tick,
        t=t,
        points=np.zeros((0, 3), np.float32),
        position=np.asarray(position, float),
        velocity=np.asarray(velocity, float),
        acceleration=np.zeros(3),
        quaternion=np.array([1.0, 0, 0, 0]),
        goal=np.asarray(goal, float),
    )


def obstacles_msg(obstacles: list[dict[str, Any]], t: float = 0.0) -> dict[str, Any]:
    """An `obstacles` message for a few obstacles given as {shape, center, radius / half_size /
    half_length, axis, motion: {width, speed, phase}}."""
    k = len(obstacles)
    shapes = np.zeros(k, np.int64)
    sizes = np.zeros((k, 3))
    axes = np.tile([0.0, 0.0, 1.0], (k, 1))
    motion = np.zeros((k, len(MotionColumn)))
    for j, ob in enumerate(obstacles):
        shape = ob["shape"]
        shapes[j] = {
            "sphere": ObstacleShape.SPHERE,
            "box": ObstacleShape.BOX,
            "cylinder": ObstacleShape.CYLINDER,
        }[shape]
        if shape == "sphere":
            sizes[j] = [ob["radius"], 0, 0]
        elif shape == "box":
            sizes[j] = ob["half_size"]
        else:
            sizes[j] = [ob["radius"], ob["half_length"], 0]
            axes[j] = ob.get("axis", [0, 0, 1])
        motion[j, [MotionColumn.BASE_X, MotionColumn.BASE_Y, MotionColumn.BASE_Z]] = ob["center"]
        if "motion" in ob:
            m = ob["motion"]
            motion[j, MotionColumn.CODE] = int(MotionKind.TREFOIL)
            motion[j, MotionColumn.WIDTH] = m["width"]
            motion[j, MotionColumn.SPEED] = m["speed"]
            motion[j, MotionColumn.PHASE] = m.get("phase", 0.0)
    return {
        "tick": 0,
        "t": t,
        "shapes": shapes,
        "centers": motion_positions(motion, t),
        "sizes": sizes,
        "axes": axes,
        "motion": motion,
    }


def in_hull(points: np.ndarray, vertices: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(n,) True where each point is a convex combination of the vertices (an LP feasibility per point)."""
    out = []
    m = len(vertices)
    a_eq = np.vstack([vertices.T, np.ones((1, m))])
    for p in points:
        res = linprog(
            np.zeros(m), A_eq=a_eq, b_eq=np.append(p, 1.0), bounds=[(-tol, None)] * m, method="highs"
        )
        out.append(res.status == 0)
    return np.array(out)
