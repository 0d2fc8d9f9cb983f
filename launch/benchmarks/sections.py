"""The sections of `launch/bench.py` (select with --only): each a function returning one JSON-ready
dict of measured figures beside their baselines from the same run."""

from __future__ import annotations

from collections.abc import Callable

from launch.benchmarks.plan import bench_plan_replay, bench_shipped_plan
from launch.paths import ROOT

# The swarm section flies whole swarms in real time (minutes): only with --only swarm.
SWARM_SIZES = (8, 16, 24, 32)
ON_REQUEST = {"swarm"}


def sections() -> dict[str, Callable[[], dict]]:
    """Section name -> a function returning its figures, in the order they run."""

    # Imported lazily so that one section's heavy imports do not slow another's figures.
    def projection() -> dict:
        from launch.benchmarks.projection import bench_projection

        return bench_projection()

    def codec() -> dict:
        from launch.benchmarks.comms import bench_codec

        return bench_codec()

    def zenoh() -> dict:
        from launch.benchmarks.comms import bench_zenoh_latency

        return bench_zenoh_latency()

    def lidar() -> dict:
        from launch.benchmarks.world import bench_lidar

        return bench_lidar()

    def world() -> dict:
        from launch.benchmarks.world import bench_world_step

        return bench_world_step()

    def tracking() -> dict:
        from launch.benchmarks.world import bench_tracking

        return bench_tracking()

    def policy() -> dict:
        import numpy as np

        from launch.benchmarks.policy import bench_memory, bench_policy
        from launch.benchmarks.world import scan_point_counts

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
        from launch.benchmarks.expert import bench_expert

        return bench_expert()

    def shipped() -> dict:
        import numpy as np

        # Beside each other in one run: the guide's route every tick (sim time's default) and on one in
        # 2, then with DAQP's projection as well, then with the GNN layers in numpy too.
        from agent.planners import DroneConfig
        from agent.projection import Projector
        from agent.projection_daqp import DAQPProjector
        from launch.benchmarks.projection_replay import compare, recorded_calls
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
        from launch.benchmarks.realtime import compare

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
