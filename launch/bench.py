"""`python launch/bench.py --json`: measured figures, each beside its baseline from the same run.

Sections (select with --only): projection (ProxQP vs OSQP on flight-like QP sequences), codec (scan message
encode+decode), zenoh (put-to-callback latency between two processes vs a TCP echo), lidar (16 drones x 1504
rays: the ray scene vs a Python mj_ray loop), world (step rate), policy (one learned plan at 1500 points and
at the default scene's median scan, FLOPs vs sgemm rate, memory), expert (replan time, 8 drones at 10%
density), tracking (Crazyflie mode: SE(3) controller errors on a figure-eight and on B-spline plans at 1
m/s, and the sim-time speed of 16 Crazyflies against the kinematic mode), shipped (the shipped model's whole
plan, scan guide and corridor QP included, 16 drones in process), replay (a recorded 16-drone flight
replayed plan by plan on one core, per-stage CPU, outputs checked: agent/plan_replay.py; `--recording`
replays a given one), and only when asked, swarm (8, 16, 24 and 32 learned agents in real time through
the real processes, each size with the per-neighbour layer routes and with the old all-layers wildcard:
launch/realtime_bench.py --compare routes). Speed figures are not asserted by tests: run this by hand
and read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable


def _sections() -> dict[str, Callable[[], dict]]:
    # Imported lazily so that one section's heavy imports do not slow another's figures.
    def projection() -> dict:
        from agent.benchmarks import bench_projection

        return bench_projection()

    def codec() -> dict:
        from comms.benchmarks import bench_codec

        return bench_codec()

    def zenoh() -> dict:
        from comms.benchmarks import bench_zenoh_latency

        return bench_zenoh_latency()

    def lidar() -> dict:
        from world.benchmarks import bench_lidar

        return bench_lidar()

    def world() -> dict:
        from world.benchmarks import bench_world_step

        return bench_world_step()

    def tracking() -> dict:
        from world.benchmarks import bench_tracking

        return bench_tracking()

    def policy() -> dict:
        import numpy as np

        from agent.policy.benchmarks import bench_memory, bench_policy
        from world.benchmarks import scan_point_counts

        # The must-show's second point count: what the default scene's LiDAR returns (median).
        counts = scan_point_counts()
        real = int(np.median(counts))
        # The reference form (ProxQP, the GNN in torch: what sim time and the model cards use) beside
        # real time's (DAQP, agent/projection_daqp.py; the GNN in numpy, agent/policy/numpy_layers.py),
        # in the same run.
        realtime = {"qp": "daqp", "gnn_layers": "numpy"}
        return {
            "plan": bench_policy(),
            "plan_realtime": bench_policy(**realtime),
            "real_scan_points": {
                "median": real,
                "p10": float(np.percentile(counts, 10)),
                "p90": float(np.percentile(counts, 90)),
                "scans": len(counts),
            },
            "plan_at_real_scan": bench_policy(n_points=real),
            "plan_at_real_scan_realtime": bench_policy(n_points=real, **realtime),
            "memory": bench_memory(),
        }

    def expert() -> dict:
        from agent.expert.benchmarks import bench_expert

        return bench_expert()

    def shipped() -> dict:
        import numpy as np

        # Beside each other in one run: the guide's route every tick (sim time's default) and on one in
        # 2, then with DAQP's projection as well, then with the GNN layers in numpy too.
        from agent.planners import DroneConfig
        from agent.projection import Projector
        from agent.projection_bench import compare, recorded_calls
        from agent.projection_daqp import DAQPProjector
        from launch.swarm import ROOT
        from world.scenarios import load_scenario

        with recorded_calls() as calls:
            guide_every_2 = bench_shipped_plan(guide_every=2)
        # Those very projections replayed through ProxQP's warm projector and DAQP's, interleaved.
        config = DroneConfig.from_scenario(load_scenario(ROOT / "scenarios" / "default.yaml"))
        replay = compare(calls, config.spline, config.limits, old=Projector, new=DAQPProjector)
        t_proxqp, t_daqp = replay.pop("times").values()
        replay.pop("excess_over_cold")
        replay["proxqp_us"] = {"p50": float(np.median(t_proxqp) * 1e6), "mean": float(t_proxqp.mean() * 1e6)}
        replay["daqp_us"] = {"p50": float(np.median(t_daqp) * 1e6), "mean": float(t_daqp.mean() * 1e6)}
        replay["ratio_p50"] = float(np.median(t_proxqp) / np.median(t_daqp))
        return {
            "every_tick": bench_shipped_plan(),
            "guide_every_2": guide_every_2,
            "guide_every_2_daqp": bench_shipped_plan(guide_every=2, qp="daqp"),
            # real time's defaults, all of them (agent/planners/settings.py REAL_TIME_*)
            "guide_every_2_daqp_numpy": bench_shipped_plan(guide_every=2, qp="daqp", gnn_layers="numpy"),
            "projection_replay": replay,
        }

    def replay() -> dict:
        return bench_plan_replay()

    def swarm() -> dict:
        from launch.realtime_bench import compare

        rows = compare("routes", list(SWARM_SIZES), ["learned"], trials=1, timeout_s=20.0)
        return {"runs": rows}

    return {
        "expert": expert,
        "projection": projection,
        "codec": codec,
        "zenoh": zenoh,
        "lidar": lidar,
        "world": world,
        "policy": policy,
        "tracking": tracking,
        "shipped": shipped,
        "replay": replay,
        "swarm": swarm,
    }


def bench_shipped_plan(
    ticks: int = 60, guide_every: int = 1, qp: str = "proxqp", gnn_layers: str = "torch"
) -> dict:
    """The shipped model's whole plan as `swarm.py --n 16` runs it (scan guide, network, corridor QP in
    real-time warm mode) on the default scene's 16 drones, in process (one core, no Zenoh): the plan
    latency percentiles over `ticks` ticks, and the wall time. guide_every: `--guide-every` (real time
    flies 2 by default, agent/planners/settings.py REAL_TIME_GUIDE_EVERY); qp: `--qp` (real time: daqp,
    REAL_TIME_QP); gnn_layers: `--gnn-layers` (real time: numpy, REAL_TIME_GNN_LAYERS)."""
    import functools

    from agent.inprocess import run_inprocess
    from agent.planners import DroneConfig
    from agent.planners.settings import resolve
    from launch.swarm import ROOT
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
    from agent.plan_replay import read_flight, replay
    from launch.swarm import ROOT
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


# The swarm section flies whole swarms in real time (minutes): only with --only swarm.
SWARM_SIZES = (8, 16, 24, 32)
ON_REQUEST = {"swarm"}


def main(argv: list[str] | None = None) -> int:
    sections = _sections()
    parser = argparse.ArgumentParser(prog="launch/bench.py", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--only", action="append", choices=sorted(sections), help="run only these sections")
    parser.add_argument(
        "--recording",
        default=None,
        metavar="RUN.mcap",
        help="replay: this recording (a sim-time flight with the section's flags) instead of a new one",
    )
    args = parser.parse_args(argv)
    if args.recording is not None:
        sections["replay"] = lambda: bench_plan_replay(args.recording)
    chosen = args.only or [name for name in sections if name not in ON_REQUEST]
    out: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m": os.getloadavg()[0],
        }
    }
    for name in chosen:
        start = time.perf_counter()
        if not args.json:
            print(f"bench: {name}...", file=sys.stderr, flush=True)
        out[name] = sections[name]()
        out[name]["bench_s"] = round(time.perf_counter() - start, 2)
    print(json.dumps(out, indent=None if args.json else 2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
