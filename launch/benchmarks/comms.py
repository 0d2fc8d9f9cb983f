"""Measured figures of the comms layer, each beside a baseline measured in the same run.

`bench_codec()`, `bench_zenoh_latency()` and `wire_sizes()` return plain dicts (`launch/bench.py --only
codec`, `--only zenoh`); the raw-Zenoh end of the latency figure is comms/latency.py's. The slower
liveliness-lease experiment is launch/benchmarks/lease.py (`launch/bench.py lease`).
"""

from __future__ import annotations

import pickle
import socket
import threading
import time
from typing import Any

import msgpack
import numpy as np

from comms import codec, keys, probe
from comms.bus import Bus
from comms.latency import latencies_from, zenoh_one_way
from comms.messages import N_CONTROL_POINTS, PlanStatus
from comms.session import Router, ZenohOptions


def _percentiles_us(samples_s: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(samples_s, dtype=np.float64) * 1e6
    return {
        "p50_us": round(float(np.percentile(a, 50)), 2),
        "p99_us": round(float(np.percentile(a, 99)), 2),
        "n": int(a.size),
    }


def sample_scan(n_points: int = 1500, seed: int = 0) -> dict[str, Any]:
    """A realistic scan payload: float32 points (as a LiDAR gives them), float64 state."""
    rng = np.random.default_rng(seed)
    return {
        "tick": 1234,
        "t": 82.27,
        "points": rng.uniform(-4.0, 4.0, size=(n_points, 3)).astype(np.float32),
        "position": rng.normal(size=3),
        "velocity": rng.normal(size=3),
        "acceleration": rng.normal(size=3),
        "quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
        "goal": rng.normal(size=3),
    }


def sample_layer(g: int = 5, dtype: type = np.float32) -> dict[str, Any]:
    return {"tick": 1234, "position": np.array([1.0, 2.0, 3.0]), "features": np.arange(g, dtype=dtype)}


def _time_loop(fn: Any, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_codec(n: int = 2000) -> dict[str, Any]:
    """Encode+decode of a 1500-point scan: comms.codec (validated) vs pickle and msgpack-of-lists."""
    msg = sample_scan()
    data = codec.encode("scan", msg)
    as_lists = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in msg.items()}

    def ours() -> None:
        codec.decode("scan", codec.encode("scan", msg))

    def pickled() -> None:
        pickle.loads(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def lists() -> None:
        # What a naive msgpack codec would do: floats as lists, arrays rebuilt on the far side.
        packed = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in msg.items()}
        d = msgpack.unpackb(msgpack.packb(packed))
        np.asarray(d["points"], dtype=np.float32)

    for fn in (ours, pickled, lists):  # warm caches and allocators
        _time_loop(fn, 50)
    return {
        "message": "scan, 1500 float32 points",
        "codec_roundtrip": _percentiles_us(_time_loop(ours, n)),
        "codec_encode": _percentiles_us(_time_loop(lambda: codec.encode("scan", msg), n)),
        "codec_decode": _percentiles_us(_time_loop(lambda: codec.decode("scan", data), n)),
        "baseline_pickle_roundtrip": _percentiles_us(_time_loop(pickled, n)),
        "baseline_msgpack_lists_roundtrip": _percentiles_us(_time_loop(lists, max(n // 4, 100))),
        "bytes": {
            "codec": len(data),
            "pickle": len(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)),
            "msgpack_lists": len(msgpack.packb(as_lists)),
        },
        "wire_bytes": wire_sizes(),
    }


def wire_sizes() -> dict[str, int]:
    """Bytes on the wire (codec payload, before Zenoh's few bytes of framing) of typical messages."""
    traj = {
        "tick": 1234,
        "t0": 82.27,
        "duration": 1.0,
        "control_points": np.zeros((N_CONTROL_POINTS, 3)),
        "status": PlanStatus.OK,
        "plan_ms": 4.2,
    }
    return {
        "layer_G5_float32": len(codec.encode("layer", sample_layer(5, np.float32))),
        "layer_G5_float64": len(codec.encode("layer", sample_layer(5, np.float64))),
        "scan_1500_float32": len(codec.encode("scan", sample_scan(1500))),
        "traj": len(codec.encode("traj", traj)),
    }


def _bus_one_way(opts: ZenohOptions, count: int, hz: float, warmup: int) -> list[float]:
    """Bus to Bus: encode, put, decode, handler; the sender puts its send time in the tick field."""
    arrivals: list[tuple[int, int, int]] = []
    done = threading.Event()

    def on_layer(key: str, msg: dict[str, Any]) -> None:
        now = time.monotonic_ns()
        seq = int(msg["features"][0])
        arrivals.append((seq, msg["tick"], now))
        if seq == count - 1:
            done.set()

    proc = None
    with Bus(opts, "bench-bus-latency") as bus:
        bus.subscribe("layer", keys.layer(0, 1), on_layer)
        try:
            proc = probe.spawn("bus-stamp", opts, "--count", str(count), "--hz", str(hz), "--id", "0")
            done.wait(count / hz + 5.0)
            proc.wait(timeout=5.0)
        finally:
            if proc is not None:
                probe.stop(proc)
    return latencies_from(arrivals, warmup)


def _tcp_one_way(count: int, hz: float, size: int, warmup: int) -> list[float]:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    arrivals: list[tuple[int, int, int]] = []

    def reader() -> None:
        conn, _ = server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn, conn.makefile("rb") as f:
            while True:
                frame = f.read(max(size, probe.STAMP.size))
                if len(frame) < probe.STAMP.size:
                    return
                now = time.monotonic_ns()
                seq, sent = probe.STAMP.unpack_from(frame)
                arrivals.append((seq, sent, now))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    proc = None
    try:
        args = ["--count", str(count), "--hz", str(hz), "--size", str(size), "--port", str(port)]
        proc = probe.spawn("tcp-stamp", ZenohOptions(), *args)
        proc.wait(timeout=count / hz + 10.0)
        th.join(5.0)
    finally:
        if proc is not None:
            probe.stop(proc)
        server.close()
    return latencies_from(arrivals, warmup)


def bench_zenoh_latency(count: int = 1200, hz: float = 1000.0, size: int | None = None) -> dict[str, Any]:
    """Put-to-callback one-way latency between two OS processes over a loopback router, vs plain TCP.

    Both sides stamp with time.monotonic_ns (one system-wide clock on Linux). Payload: a layer
    message's size by default. Raw Zenoh in peer mode (direct after gossip) and client mode (relayed by
    the router), and Bus to Bus (codec both ends, peer mode), against a TCP socket at the same rate.
    """
    size = size or wire_sizes()["layer_G5_float32"]
    warmup = min(200, count // 5)
    out: dict[str, Any] = {"payload_bytes": size, "rate_hz": hz}
    with Router() as router:
        out["zenoh_peer"] = _percentiles_us(zenoh_one_way(router.options(), count, hz, size, warmup))
        out["zenoh_client"] = _percentiles_us(
            zenoh_one_way(router.options(mode="client"), count, hz, size, warmup)
        )
        out["bus_peer_layer_msg"] = _percentiles_us(_bus_one_way(router.options(), count, hz, warmup))
    out["baseline_tcp"] = _percentiles_us(_tcp_one_way(count, hz, size, warmup))
    return out
