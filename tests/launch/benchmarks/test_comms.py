"""The comms benchmark functions (launch/benchmarks/comms.py, comms/latency.py): their shapes."""

from __future__ import annotations

import pytest

from launch.benchmarks import comms as benchmarks


def test_bench_codec_and_sizes_shape() -> None:
    out = benchmarks.bench_codec(n=50)
    assert out["codec_roundtrip"]["p50_us"] > 0 and out["baseline_pickle_roundtrip"]["p50_us"] > 0
    sizes = benchmarks.wire_sizes()
    assert sizes["layer_G5_float32"] < 200 and 18000 < sizes["scan_1500_float32"] < 18600


@pytest.mark.slow
def test_bench_zenoh_latency_runs() -> None:
    out = benchmarks.bench_zenoh_latency(count=300, hz=500.0)
    for k in ("zenoh_peer", "zenoh_client", "bus_peer_layer_msg", "baseline_tcp"):
        assert out[k]["n"] > 200 and 0 < out[k]["p50_us"] < 50_000
