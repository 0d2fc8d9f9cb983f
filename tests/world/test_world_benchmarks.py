"""The benchmark functions run and report sane numbers (small sizes: this is not the benchmark)."""

from __future__ import annotations

from world.benchmarks import bench_lidar, bench_world_step


def test_bench_lidar_reports_both_paths():
    r = bench_lidar(n_agents=4, rounds=2, loop_rounds=1)
    assert r["rays_per_scan"] == 1504
    assert r["multiray_ms_per_round_p50"] > 0 and r["python_loop_ms_per_round_p50"] > 0


def test_bench_world_step_reports_real_time_factor():
    r = bench_world_step(n_agents=4, ticks=10)
    assert r["ticks"] == 10 and r["x_real_time"] > 0
