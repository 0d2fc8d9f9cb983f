"""bench_expert() (launch/benchmarks/expert.py) runs and reports what it says."""

from launch.benchmarks.expert import bench_expert


def test_bench_expert_reports_replan_percentiles():
    out = bench_expert(ticks=2)
    assert out["agents"] == 8 and out["replans"] == 16
    assert 0 < out["replan_ms"]["p50"] <= out["replan_ms"]["p99"] <= out["replan_ms"]["max"]
    assert abs(out["density"] - 0.10) < 0.01
