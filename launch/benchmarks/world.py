"""Micro-benchmarks of the world core, each returning a JSON-ready dict (`launch/bench.py --only lidar`,
`--only world`, `--only tracking`): LiDAR rounds (the ray scene against the per-ray Python loop, same
run, same poses), the world's step rate with 16 kinematic drones flying straight at their goals, and the
Crazyflie mode's tracking errors and speed against the kinematic mode (`bench_tracking`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from comms.trajectory import BSpline
from launch.paths import ROOT
from world.scenarios import expand, load_scenario
from world.sim import World

DEFAULT_SCENARIO = ROOT / "scenarios" / "default.yaml"


def _world(n_agents: int, scenario: str | Path = DEFAULT_SCENARIO, seed: int = 0) -> World:
    return World(expand(load_scenario(scenario), n_agents=n_agents, seed=seed))


def straight_line_control_points(position: np.ndarray, velocity: np.ndarray, horizon: float) -> np.ndarray:
    """Control points (10, 3) of the constant-velocity trajectory p(t) = position + velocity t: a
    B-spline reproduces a straight line when its control points sit at the Greville abscissae."""
    from comms.trajectory import BSpline

    knots = BSpline(horizon).knots
    greville = np.array([knots[i + 1 : i + 4].mean() for i in range(len(knots) - 4)])
    return np.asarray(position, dtype=float) + greville[:, None] * np.asarray(velocity, dtype=float)


def commit_straight(world: World, i: int, speed: float, horizon: float) -> None:
    """Commit a straight line at `speed` towards agent i's goal that stops on the goal: the
    constant-velocity control points, clipped at the goal (the B-spline then eases into it)."""
    from comms.trajectory import BSpline

    s = world.state(i)
    delta = s.goal - s.position
    dist = float(np.linalg.norm(delta))
    direction = np.zeros(3) if dist < 1e-9 else delta / dist
    knots = BSpline(horizon).knots
    greville = np.array([knots[j + 1 : j + 4].mean() for j in range(len(knots) - 4)])
    cp = s.position + np.minimum(greville * speed, dist)[:, None] * direction
    world.commit(i, world.t, cp, horizon)


def scan_point_counts(
    n_agents: int = 16, ticks: int = 45, scenario: str | Path = DEFAULT_SCENARIO
) -> list[int]:
    """The number of returns in each scan of `scenario`'s drones flying straight at their goals at half
    their v_max for `ticks` ticks (3 s at 15 Hz): the point count a real scan hands the planner, for the
    policy benchmark. A drone that collides drops out (it has no scan)."""
    world = _world(n_agents, scenario)
    speed = 0.5 * float(np.min(world.scenario.limits.v_max))
    counts: list[int] = []
    for _ in range(ticks):
        for i in range(n_agents):
            commit_straight(world, i, speed, world.scenario.limits.horizon)
        world.advance()
        counts += [len(p) for p in world.scans(list(range(n_agents))).values() if len(p)]
    return counts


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


def _replan(world: World, i: int, target: np.ndarray) -> None:
    """Commit a plan from drone i's measured state fitted to `target` samples (a planner's commit)."""
    from world.tracking import fit_plan

    st = world.state(i)
    horizon = world.scenario.limits.horizon
    world.commit(i, world.t, fit_plan(st.position, st.velocity, st.acceleration, target, horizon), horizon)


def _bspline_plans(speed: float, n_agents: int, length: float) -> dict:
    """Crazyflies side by side (1 m apart) flying `length` m along x at `speed` from rest to rest on a chain
    of 3 s B-spline commits, each fitted to straight flight at the goal from the previous commit's end state
    (its reference, so the chain is smooth and the controller's position loop stays closed): the world's
    own tracking record of every drone (position error against the committed reference)."""
    from world.scenarios import parse_scenario
    from world.tracking import crazyflie_scenario, fit_plan, straight_plan_target

    ends = [([0.0, float(k), 2.0], [length, float(k), 2.0]) for k in range(n_agents)]
    world = World(expand(parse_scenario(crazyflie_scenario(ends, timeout_s=length / speed + 20))))
    horizon = world.scenario.limits.horizon
    state = [(np.array(s, dtype=float), np.zeros(3), np.zeros(3)) for s, _ in ends]
    next_commit = 0.0
    while not world.done():
        if world.t >= next_commit - 1e-9:
            for i in world.flying():
                p, v, acc = state[i]
                cp = fit_plan(
                    p, v, acc, straight_plan_target(p, world.state(i).goal, speed, horizon), horizon
                )
                world.commit(i, world.t, cp, horizon)
                spline = BSpline(horizon)
                state[i] = tuple(spline.evaluate(cp, horizon, k)[0] for k in range(3))  # type: ignore[assignment]
            next_commit = world.t + horizon
        world.advance()
    result = world.result()
    rms = [a["tracking_rms_m"] for a in result["agents"]]
    mx = [a["tracking_max_m"] for a in result["agents"]]
    return {
        "speed_m_s": speed,
        "n_agents": n_agents,
        "length_m": length,
        "reached": result["status_counts"]["reached"],
        "mean_travel_time_s": result["mean_travel_time_s"],
        "rms_m": float(np.sqrt(np.mean(np.square(rms)))),
        "max_m": float(np.max(mx)),
        "saturated_share": float(np.mean([a["motor_saturation_share"] for a in result["agents"]])),
    }


def _figure_eight_commits(mean_speed: float, from_measured: bool, loops: float = 1.0) -> dict:
    """One Crazyflie in the world flying a figure-eight handed over as a 3 s B-spline commit every tick,
    fitted to the figure's next 3 s. `from_measured`: each commit starts from the drone's measured state
    (as the project's planners do), else from the figure's own state (a planner replanning from its
    reference). Errors against the analytic figure-eight, after the first second."""
    from world.scenarios import parse_scenario
    from world.tracking import FigureEight, crazyflie_scenario, fit_plan

    fig = FigureEight(mean_speed=mean_speed)
    p0, v0, _, _ = fig.derivatives(np.array([0.0]))
    far = [10.0, 10.0, 10.0]  # a goal it never reaches, so it flies (and is judged) throughout
    scenario = crazyflie_scenario([(list(p0[0]), far)], timeout_s=fig.period * loops + 5)
    world = World(expand(parse_scenario(scenario)))
    world.data.qvel[world.index.drone_qvel[0] : world.index.drone_qvel[0] + 3] = v0[0]  # start on the figure
    horizon = world.scenario.limits.horizon
    samples = np.linspace(0.0, horizon, 61)
    errors = []
    while world.t < fig.period * loops - 1e-9:
        target = fig.derivatives(world.t + samples)[0]
        if from_measured:
            st = world.state(0)
            p, v, acc = st.position, st.velocity, st.acceleration
        else:
            p, v, acc, _ = (x[0] for x in fig.derivatives(np.array([world.t])))
        world.commit(0, world.t, fit_plan(p, v, acc, target, horizon), horizon)
        world.advance()
        if world.t > 1.0:
            errors.append(
                float(np.linalg.norm(world.state(0).position - fig.derivatives(np.array([world.t]))[0][0]))
            )
    return {
        "mean_speed_m_s": mean_speed,
        "from_measured_state": from_measured,
        "vs_figure_rms_m": float(np.sqrt(np.mean(np.square(errors)))),
        "vs_figure_max_m": float(np.max(errors)),
    }


def _speed(n_agents: int, ticks: int) -> dict:
    """Sim seconds per wall second of `advance` with n_agents drones flying plans at 1 m/s through the
    forest, kinematic (forest-d10-n8.yaml) and Crazyflie (forest-d10-n8-crazyflie.yaml), same run. No
    LiDAR; planning (the fit) is not timed."""
    from world.tracking import straight_plan_target

    scen = DEFAULT_SCENARIO.parent
    out: dict = {}
    for label, name in (("kinematic", "forest-d10-n8.yaml"), ("crazyflie", "forest-d10-n8-crazyflie.yaml")):
        world = _world(n_agents, scen / name)
        horizon = world.scenario.limits.horizon
        wall = 0.0
        for _ in range(ticks):
            for i in world.flying():
                st = world.state(i)
                _replan(world, i, straight_plan_target(st.position, st.goal, 1.0, horizon))
            t0 = time.perf_counter()
            world.advance()
            wall += time.perf_counter() - t0
        out[label] = {
            "inner_steps_per_tick": int(np.ceil(world.tick_dt / world.physics_dt - 1e-9)),
            "ms_per_tick": wall / ticks * 1e3,
            "x_real_time": ticks * world.tick_dt / wall,
            "collided": sum(world.status(i).value == "collided" for i in range(n_agents)),
        }
    out["n_agents"] = n_agents
    out["ticks"] = ticks
    out["crazyflie_slowdown_vs_kinematic"] = out["crazyflie"]["ms_per_tick"] / out["kinematic"]["ms_per_tick"]
    return out


def bench_tracking(n_agents: int = 16, ticks: int = 45) -> dict:
    """Crazyflie mode: position tracking errors of the SE(3) controller (the controller alone on an
    analytic figure-eight at 0.76 m/s mean, Crazyswarm's anchor, and 1 m/s; the same figure-eight handed
    over as 15 Hz B-spline commits; B-spline plans at 1 m/s) and the sim-time speed of `n_agents`
    Crazyflies against the kinematic mode in the same run."""
    from world.tracking import FigureEight, fly_reference

    figure = {}
    for speed in (0.76, 1.0):
        fig = FigureEight(mean_speed=speed)
        figure[f"{speed:.2f}_m_s"] = {"period_s": fig.period, **fly_reference(fig, fig.period)}
    return {
        "figure_eight_controller": figure,
        "figure_eight_commits_from_reference": _figure_eight_commits(0.76, from_measured=False),
        "figure_eight_commits_from_measured_state": _figure_eight_commits(0.76, from_measured=True),
        "bspline_plans": _bspline_plans(1.0, 4, 8.0),
        "speed": _speed(n_agents, ticks),
        "anchor": "Crazyswarm (Preiss et al. 2017): under 2 cm mean error on a figure-eight at 0.76 m/s mean",
    }
