"""The shipped model's plan time, two ways: `bench_shipped_plan()` (its whole plan, scan guide and
corridor QP included, 16 drones in process: `launch/bench.py --only shipped`) and `bench_plan_replay()`
(a recorded 16-drone flight replayed plan by plan on one core, per-stage CPU, outputs checked:
agent/plan_replay.py; `launch/bench.py --only replay [--recording RUN.mcap]`)."""

from __future__ import annotations

import os
import sys
import time

from launch.paths import ROOT


def bench_shipped_plan(
    ticks: int = 60, guide_every: int = 1, qp: str = "proxqp", gnn_layers: str = "torch"
) -> dict:
    """The shipped model's whole plan as `swarm.py --n 16` runs it (scan guide, network, corridor QP in
    real-time warm mode) on the default scene's 16 drones, in process (one core, no Zenoh): the plan
    latency percentiles over `ticks` ticks, and the wall time. guide_every: `--guide-every` (real time
    flies 2 by default, agent/planners/settings.py REAL_TIME_GUIDE_EVERY); qp: `--qp` (real time: daqp,
    REAL_TIME_QP); gnn_layers: `--gnn-layers` (real time: numpy, REAL_TIME_GNN_LAYERS)."""
    import functools

    from agent.planners import DroneConfig
    from agent.planners.settings import resolve
    from launch.evaluation.inprocess import run_inprocess
    from world.scenarios import expand, load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "default.yaml")
    config = DroneConfig.from_scenario(scenario)
    try:
        settings = resolve(
            config, sim_time=False, planner="learned", guide_every=guide_every, qp=qp, gnn_layers=gnn_layers
        )
    except ValueError as err:  # no shipped model for the scene
        raise RuntimeError(f"bench --only shipped: {err}") from None
    planner = functools.partial(settings.build, config, sim_time=False)

    result = run_inprocess(expand(scenario, n_agents=16), planner, max_ticks=ticks)
    m = result["measurements"]
    return {
        "scene": "default, 16 drones",
        "ticks": ticks,
        "guide_every": guide_every,
        "qp": qp,
        "gnn_layers": gnn_layers,
        "plan_ms": m["plan_ms"],
        "wall_s": m["wall_s"],
    }


def replay_flags(scenario: object) -> list[str]:
    """The learned agents' planner flags as real time flies them by default (the shipped model, its
    scan corridor, the real-time defaults of agent/planners/settings.py), every one written out: the
    recorded flight and its replay both take these. ValueError where no model ships for the scene."""
    from agent.planners import DroneConfig
    from agent.planners.settings import resolve

    return resolve(DroneConfig.from_scenario(scenario), sim_time=False, planner="learned").to_argv()


def bench_plan_replay(recording: str | None = None, n_agents: int = 16) -> dict:
    """The plan-time figure that counts: a recorded 16-drone flight of the default scene, the shipped
    model with real time's planner settings, replayed through fresh planners one agent after another on
    one core and one thread (agent/plan_replay.py), with each plan's CPU by stage and the check that
    every replayed trajectory is the one the agent sent. The flight is recorded first, in sim time
    (`swarm.py --sim-time`: every agent plans every tick on its neighbours' messages of the tick before,
    so the replay must match it exactly), unless `recording` names a run.mcap flown with these flags."""
    import subprocess
    import tempfile
    from pathlib import Path

    import torch

    from agent import __main__ as agent_main
    from agent import guide_kernels
    from agent.plan_replay import read_flight, replay
    from world.scenarios import load_scenario

    scenario_path = ROOT / "scenarios" / "default.yaml"
    scenario = load_scenario(scenario_path)
    try:
        flags = replay_flags(scenario)
    except ValueError as err:  # no shipped model for the scene
        raise RuntimeError(f"bench --only replay: {err}") from None
    with tempfile.TemporaryDirectory() as tmp:
        if recording is None:
            argv = [sys.executable, str(ROOT / "launch" / "swarm.py"), "--n", str(n_agents), "--sim-time"]
            argv += [*flags, "--out", tmp, "--quiet"]
            started = time.perf_counter()
            done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
            if done.returncode != 0:
                raise RuntimeError(f"bench --only replay: the recorded flight failed: {done.stderr[-2000:]}")
            recorded_s = time.perf_counter() - started
            recording = str(sorted(Path(tmp).glob("*/run.mcap"))[-1])
        else:
            recorded_s = None
        flight = read_flight(recording)

    def planner(agent_id: int) -> object:
        args = agent_main.parse_args(
            ["--id", str(agent_id), "--scenario", str(scenario_path), *flags, "--sim-time"]
        )
        return agent_main.planner_from_args(args, scenario)

    # The compiled guide search loaded first, as the fork server loads it before the agents exist: its
    # one-off load is not a plan's cost.
    guide_kernels.ready()
    # One core, one thread: the plan's own cost, not the machine's parallelism.
    cores, threads = os.sched_getaffinity(0), torch.get_num_threads()
    os.sched_setaffinity(0, {min(cores)})
    torch.set_num_threads(1)
    try:
        report = replay(flight, planner)
    finally:
        os.sched_setaffinity(0, cores)
        torch.set_num_threads(threads)
    return {
        "scene": f"default, {len(flight.agents)} drones, sim time",
        "flags": " ".join(flags),
        "recording": "recorded for this run" if recorded_s is not None else recording,
        "recorded_s": recorded_s,
        **report.summary(),
    }
