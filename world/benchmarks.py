"""Micro-benchmarks of the world core, each returning a JSON-ready dict (the lead's `launch/bench.py`
collects them): LiDAR rounds (the ray scene against the per-ray Python loop, same run, same poses) and
the world's step rate with 16 kinematic drones flying straight at their goals.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from world.scenarios import expand, load_scenario
from world.sim import World

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "default.yaml"


def _world(n_agents: int, scenario: str | Path = DEFAULT_SCENARIO, seed: int = 0) -> World:
    return World(expand(load_scenario(scenario), n_agents=n_agents, seed=seed))


def straight_line_control_points(position: np.ndarray, velocity: np.ndarray, horizon: float) -> np.ndarray:
    """Control points (10, 3) of the constant-velocity trajectory p(t) = position + velocity t: a
    B-spline reproduces a straight line when its control points sit at the Greville abscissae."""
    from agent.trajectory import BSpline

    knots = BSpline(horizon).knots
    greville = np.array([knots[i + 1 : i + 4].mean() for i in range(len(knots) - 4)])
    return np.asarray(position, dtype=float) + greville[:, None] * np.asarray(velocity, dtype=float)


def commit_straight(world: World, i: int, speed: float, horizon: float) -> None:
    """Commit a straight line at `speed` towards agent i's goal that stops on the goal: the
    constant-velocity control points, clipped at the goal (the B-spline then eases into it)."""
    from agent.trajectory import BSpline

    s = world.state(i)
    delta = s.goal - s.position
    dist = float(np.linalg.norm(delta))
    direction = np.zeros(3) if dist < 1e-9 else delta / dist
    knots = BSpline(horizon).knots
    greville = np.array([knots[j + 1 : j + 4].mean() for j in range(len(knots) - 4)])
    cp = s.position + np.minimum(greville * speed, dist)[:, None] * direction
    world.commit(i, world.t, cp, horizon)


def bench_lidar(n_agents: int = 16, rounds: int = 40, loop_rounds: int = 4) -> dict:
    """ms per round of scans of all drones (p50), in the default scenario with the drones flown
    1 s in (so that they see obstacles and each other): the world's path (the ray scene on 2
    threads) against the Python loop over mj_ray (the baseline), one mj_multiRay per drone on the
    world's own model (the path before the ray scene) and the scene on one thread. Each path runs
    its rounds back to back, as the world does; the blocks go round twice."""
    world = _world(n_agents)
    for i in range(n_agents):  # fly a few ticks in so the scans are not only empty sky at the rim
        commit_straight(world, i, 3.0, world.scenario.limits.horizon)
    for _ in range(15):
        world.advance()
    lidar, data = world.lidar, world.data
    bodies = [int(b) for b in world.index.drone_body]
    paths = {
        "scene_2_threads": lambda: lidar.scan_many(data, bodies, threads=2),
        "scene_1_thread": lambda: lidar.scan_many(data, bodies, threads=1),
        "world_model_multiray": lambda: [lidar.scan_world_model(data, b) for b in bodies],
        "python_loop": lambda: [lidar.scan_loop(data, b) for b in bodies],
    }

    def timed_ms(fn: Callable[[], object]) -> float:
        t0 = time.perf_counter()
        fn()
        return (time.perf_counter() - t0) * 1e3

    times: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(2):  # two blocks per path, one after the other: drifts in machine load hit all
        for name, fn in paths.items():
            fn()  # a warm-up round: the first call after another path's pays for waking the cores
            block = loop_rounds if name == "python_loop" else rounds
            times[name] += [timed_ms(fn) for _ in range(max(1, block // 2))]
    p50 = {name: float(np.percentile(t, 50)) for name, t in times.items()}
    points = [len(p) for p in lidar.scan_many(data, bodies)]
    return {
        "n_agents": n_agents,
        "rays_per_scan": len(lidar.body_directions),
        "mean_points_per_scan": float(np.mean(points)),
        "scene_pieces": lidar.scene.n_pieces,
        **{f"{name}_ms_per_round_p50": v for name, v in p50.items()},
        "scene_2_threads_ms_per_round_p90": float(np.percentile(times["scene_2_threads"], 90)),
        "speedup_vs_python_loop": p50["python_loop"] / p50["scene_2_threads"],
        "speedup_vs_world_model_multiray": p50["world_model_multiray"] / p50["scene_2_threads"],
        "target_ms": 10.0,
        "meets_target": p50["scene_2_threads"] <= 10.0,
    }


def bench_world_step(n_agents: int = 16, ticks: int = 150, with_scans: bool = False) -> dict:
    """World step rate with `n_agents` kinematic drones re-committing a straight line every tick, as
    ticks per second and multiples of real time (sim seconds per wall second). The commits are
    timed too (they are part of a tick); `with_scans` adds every drone's LiDAR scan."""
    world = _world(n_agents)
    horizon = world.scenario.limits.horizon
    t0 = time.perf_counter()
    done = 0
    for _ in range(ticks):  # keeps stepping after drones finish: a finished world still ticks
        for i in world.flying():
            commit_straight(world, i, 3.0, horizon)
        world.advance()
        if with_scans:
            for i in range(n_agents):
                world.scan(i)
        done += 1
    wall = time.perf_counter() - t0
    return {
        "n_agents": n_agents,
        "ticks": done,
        "with_scans": with_scans,
        "inner_steps_per_tick": int(np.ceil(world.tick_dt / world.physics_dt - 1e-9)),
        "ticks_per_s": done / wall,
        "x_real_time": done * world.tick_dt / wall,
    }


if __name__ == "__main__":  # pragma: no cover - manual use
    import json

    print(
        json.dumps(
            {
                "lidar": bench_lidar(),
                "world_step": bench_world_step(),
                "world_step_with_scans": bench_world_step(with_scans=True),
            },
            indent=2,
        )
    )
