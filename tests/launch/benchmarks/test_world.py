"""The world benchmark functions (launch/benchmarks/world.py) run and report sane numbers (small
sizes: this is not the benchmark)."""

from __future__ import annotations

from launch.benchmarks.world import bench_lidar, bench_world_step, scan_point_counts


def test_bench_lidar_reports_every_path():
    r = bench_lidar(n_agents=4, rounds=2, loop_rounds=1)
    assert r["rays_per_scan"] == 1504 and r["scene_pieces"] > 0
    for path in ("scene_2_threads", "scene_1_thread", "world_model_multiray", "python_loop"):
        assert r[f"{path}_ms_per_round_p50"] > 0
    assert r["meets_target"] == (r["scene_2_threads_ms_per_round_p50"] <= r["target_ms"])


def test_bench_world_step_reports_real_time_factor():
    r = bench_world_step(n_agents=4, ticks=10)
    assert r["ticks"] == 10 and r["x_real_time"] > 0


def test_scan_point_counts_are_real_returns_within_the_cap():
    counts = scan_point_counts(n_agents=4, ticks=3)
    assert 0 < len(counts) <= 12  # one per drone with returns per tick
    assert all(0 < c <= 1500 for c in counts)  # the scenario's max_points
