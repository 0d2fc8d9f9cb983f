"""Codec: round trips of every kind, and every kind of malformed message rejected with its field named."""

from __future__ import annotations

import json
import os
from typing import Any

import msgpack
import numpy as np
import pytest

from comms import codec, keys
from comms.codec import MessageError
from comms.messages import (
    KINDS,
    MAX_SCAN_POINTS,
    OBSTACLE_MOTION_P,
    SCHEMA_VERSION,
    AgentStatus,
    PlanStatus,
    schema,
)

RNG = np.random.default_rng(0)


def valid(kind: str) -> dict[str, Any]:
    v3 = RNG.normal(size=3)
    return {
        "scan": {
            "tick": 5,
            "t": 0.33,
            "points": RNG.normal(size=(1500, 3)).astype(np.float32),
            "position": v3,
            "velocity": v3,
            "acceleration": v3,
            "quaternion": np.array([1.0, 0, 0, 0]),
            "goal": v3,
        },
        "layer": {"tick": 5, "position": v3, "features": RNG.normal(size=5).astype(np.float32)},
        "traj": {
            "tick": 5,
            "t0": 0.33,
            "duration": 1.0,
            "control_points": RNG.normal(size=(10, 3)),
            "status": PlanStatus.FALLBACK,
            "plan_ms": 3.5,
        },
        "clock": {"tick": 5, "t": 0.33, "mode": "simtime"},
        "poses": {
            "tick": 5,
            "t": 0.33,
            "ids": np.arange(3),
            "positions": RNG.normal(size=(3, 3)),
            "velocities": RNG.normal(size=(3, 3)),
            "statuses": ["flying", AgentStatus.REACHED, "lost"],
        },
        "event": {
            "tick": 5,
            "t": 0.33,
            "kind": "collision",
            "agent": 2,
            "partner": "obstacle:4",
            "detail": "",
        },
        "result": {"json": json.dumps({"success": True, "agents": []})},
        "stop": {"tick": 15, "t": 1.0, "agent": 5, "duration_s": 2.0, "detail": "launch/swarm.py --stop"},
        "obstacles": {
            "tick": 0,
            "t": 0.0,
            "shapes": np.array([0, 1, 2]),
            "centers": RNG.normal(size=(3, 3)),
            "sizes": np.abs(RNG.normal(size=(3, 3))),
            "axes": np.tile([0.0, 0.0, 1.0], (3, 1)),
            "motion": np.zeros((3, OBSTACLE_MOTION_P)),
        },
    }[kind]


def equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("kind", KINDS)
def test_round_trip(kind: str) -> None:
    msg = valid(kind)
    out = codec.decode(kind, codec.encode(kind, msg))
    assert set(out) == set(msg)
    for name, value in msg.items():
        want = np.asarray(value) if isinstance(value, np.ndarray) else value
        if isinstance(value, list):
            want = [str(getattr(v, "value", v)) for v in value]
        assert equal(want, out[name]), name
        if isinstance(value, np.ndarray):
            assert out[name].dtype == value.dtype and out[name].flags.writeable


def test_arrays_travel_as_bytes_not_lists() -> None:
    raw = msgpack.unpackb(codec.encode("scan", valid("scan")))
    assert raw["v"] == SCHEMA_VERSION and raw["msg"] == "scan"
    assert raw["points"]["dtype"] == "float32" and raw["points"]["shape"] == [1500, 3]
    assert isinstance(raw["points"]["data"], bytes) and len(raw["points"]["data"]) == 1500 * 3 * 4


def test_big_endian_and_non_contiguous_inputs_are_normalised() -> None:
    pts = np.asfortranarray(RNG.normal(size=(20, 3))).astype(">f8")
    msg = dict(valid("scan"), points=pts)
    out = codec.decode("scan", codec.encode("scan", msg))
    assert np.array_equal(out["points"], pts) and out["points"].dtype == np.float64


def test_lists_accepted_on_encode_with_default_dtype() -> None:
    msg = dict(valid("layer"), position=[0, 1, 2], features=[0.5] * 5)
    out = codec.decode("layer", codec.encode("layer", msg))
    assert out["position"].dtype == np.float64 and out["features"].dtype == np.float64
    assert codec.decode_any(codec.encode("layer", msg))[0] == "layer"


def test_empty_scan_and_max_points() -> None:
    for m in (0, MAX_SCAN_POINTS):
        msg = dict(valid("scan"), points=np.zeros((m, 3), np.float32))
        assert codec.decode("scan", codec.encode("scan", msg))["points"].shape == (m, 3)


def _encode_raw(kind: str, fields: dict[str, Any], **header: Any) -> bytes:
    """Bypass validation: what a buggy or hostile publisher could send."""

    def arr(a: np.ndarray) -> dict[str, Any]:
        data = a.astype(a.dtype.newbyteorder("<")).tobytes()
        return {"dtype": a.dtype.name, "shape": list(a.shape), "data": data}

    out: dict[str, Any] = {"v": SCHEMA_VERSION, "msg": kind, **header}
    out.update({k: arr(v) if isinstance(v, np.ndarray) else v for k, v in fields.items()})
    return msgpack.packb(out)


# (kind, mutation of a valid payload, field named, code)
BAD: list[tuple[str, Any, str, str]] = [
    ("scan", lambda m: m.pop("points"), "points", "missing"),
    ("scan", lambda m: m.update(extra=1), "extra", "unknown"),
    ("scan", lambda m: m.update(tick="5"), "tick", "type"),
    ("scan", lambda m: m.update(tick=True), "tick", "type"),
    ("scan", lambda m: m.update(tick=-1), "tick", "range"),
    ("scan", lambda m: m.update(t=float("nan")), "t", "nonfinite"),
    ("scan", lambda m: m.update(t=float("inf")), "t", "nonfinite"),
    ("scan", lambda m: m.update(points=np.full((4, 3), np.nan, np.float32)), "points", "nonfinite"),
    ("scan", lambda m: m.update(position=np.array([0, np.inf, 0])), "position", "nonfinite"),
    ("scan", lambda m: m.update(points=np.zeros((4, 2), np.float32)), "points", "shape"),
    ("scan", lambda m: m.update(points=np.zeros((MAX_SCAN_POINTS + 1, 3), np.float32)), "points", "shape"),
    ("scan", lambda m: m.update(points=np.zeros(12, np.float32)), "points", "shape"),
    ("scan", lambda m: m.update(quaternion=np.zeros(3)), "quaternion", "shape"),
    ("scan", lambda m: m.update(points=np.zeros((4, 3), np.int32)), "points", "dtype"),
    ("scan", lambda m: m.update(points=np.zeros((4, 3), np.float16)), "points", "dtype"),
    ("layer", lambda m: m.update(features=np.zeros(0, np.float32)), "features", "shape"),
    ("layer", lambda m: m.update(features=np.zeros(65, np.float32)), "features", "shape"),
    ("layer", lambda m: m.update(features="abc"), "features", "type"),
    ("traj", lambda m: m.update(status="infeasible"), "status", "choice"),
    ("traj", lambda m: m.update(duration=0.0), "duration", "range"),
    ("traj", lambda m: m.update(plan_ms=-1.0), "plan_ms", "range"),
    ("traj", lambda m: m.update(control_points=np.zeros((9, 3))), "control_points", "shape"),
    ("clock", lambda m: m.update(mode="fast"), "mode", "choice"),
    ("poses", lambda m: m.update(statuses=["flying"]), "statuses", "shape"),
    ("poses", lambda m: m.update(positions=np.zeros((2, 3))), "positions", "shape"),
    ("poses", lambda m: m.update(statuses=["flying", "reached", "dancing"]), "statuses[2]", "choice"),
    ("poses", lambda m: m.update(ids=np.arange(3.0)), "ids", "dtype"),
    ("event", lambda m: m.update(kind="boom"), "kind", "choice"),
    ("event", lambda m: m.update(agent=1.5), "agent", "type"),
    ("event", lambda m: m.update(tick=-2), "tick", "range"),
    ("result", lambda m: m.update(json="{not json"), "json", "format"),
    ("result", lambda m: m.update(json="[1, 2]"), "json", "format"),
    ("obstacles", lambda m: m.update(shapes=np.array([0, 1, 7])), "shapes", "choice"),
    ("obstacles", lambda m: m.update(motion=np.zeros((3, 2))), "motion", "shape"),
    ("stop", lambda m: m.pop("duration_s"), "duration_s", "missing"),
    ("stop", lambda m: m.pop("agent"), "agent", "missing"),
    ("stop", lambda m: m.update(duration_s=0.0), "duration_s", "range"),
    ("stop", lambda m: m.update(duration_s=-2.0), "duration_s", "range"),
    ("stop", lambda m: m.update(duration_s=float("inf")), "duration_s", "nonfinite"),
    ("stop", lambda m: m.update(duration_s="2"), "duration_s", "type"),
    ("stop", lambda m: m.update(agent=-1), "agent", "range"),
    ("stop", lambda m: m.update(agent=True), "agent", "type"),
    ("stop", lambda m: m.update(agent=5.0), "agent", "type"),
    ("stop", lambda m: m.update(tick=-1), "tick", "range"),
    ("stop", lambda m: m.update(t=float("nan")), "t", "nonfinite"),
    ("stop", lambda m: m.update(detail=None), "detail", "type"),
    ("stop", lambda m: m.update(detail="x" * 5000), "detail", "range"),
    ("stop", lambda m: m.update(signal="SIGSTOP"), "signal", "unknown"),
]


@pytest.mark.parametrize(("kind", "mutate", "field", "code"), BAD, ids=[f"{b[0]}-{b[2]}-{b[3]}" for b in BAD])
def test_rejected_on_encode_and_decode(kind: str, mutate: Any, field: str, code: str) -> None:
    msg = valid(kind)
    mutate(msg)
    with pytest.raises(MessageError) as e:
        codec.encode(kind, msg)
    assert (e.value.field, e.value.code) == (field, code)
    assert field in str(e.value) and kind in str(e.value)
    # The same payload arriving from a publisher that skipped validation.
    with pytest.raises(MessageError) as e:
        codec.decode(kind, _encode_raw(kind, msg))
    assert e.value.field == field, str(e.value)
    assert field in str(e.value)


def test_stop_notices_travel_on_their_own_key_and_must_arrive() -> None:
    # The launcher's stop notice for a remote agent (launch/swarm.py -> launch/host.py).
    assert keys.kind_for_key(keys.LAUNCH_STOPS) == "stop" and keys.kind_for_key(keys.LAUNCH_KILLS) == "event"
    assert keys.LAUNCH_STOPS.startswith(keys.ALL_LAUNCH.removesuffix("**"))
    assert schema("stop").reliable  # blocking congestion control: a dropped notice is a fault not injected
    msg = valid("stop")
    kind, out = codec.decode_any(codec.encode("stop", msg))
    assert kind == "stop" and out == msg and type(out["duration_s"]) is float
    # An int duration is a number of seconds, as for every float field.
    assert codec.decode("stop", codec.encode("stop", dict(msg, duration_s=2)))["duration_s"] == 2.0
    with pytest.raises(MessageError, match=r"stop\.duration_s"):
        codec.encode("stop", dict(msg, duration_s=0))


def test_newer_schema_version_rejected() -> None:
    data = _encode_raw("layer", valid("layer"), v=SCHEMA_VERSION + 1)
    with pytest.raises(MessageError, match="newer") as e:
        codec.decode("layer", data)
    assert (e.value.field, e.value.code) == ("v", "version")
    for v in (0, "1", None):
        with pytest.raises(MessageError) as e:
            codec.decode("layer", _encode_raw("layer", valid("layer"), v=v))
        assert e.value.field == "v"


def test_wrong_kind_rejected() -> None:
    with pytest.raises(MessageError) as e:
        codec.decode("scan", codec.encode("layer", valid("layer")))
    assert e.value.field == "msg" and "layer" in str(e.value)
    with pytest.raises(MessageError, match="valid kinds"):
        codec.encode("scna", {})


def test_malformed_array_maps() -> None:
    msg = valid("layer")
    good = msgpack.unpackb(codec.encode("layer", msg))
    cases = {
        "short data": dict(good["features"], data=good["features"]["data"][:-1]),
        "huge shape": dict(good["features"], shape=[10**15]),
        "negative dim": dict(good["features"], shape=[-5]),
        "extra key": dict(good["features"], order="F"),
        "unknown dtype": dict(good["features"], dtype="complex64"),
        "data not bytes": dict(good["features"], data="abcd"),
        "not a map": [1.0, 2.0, 3.0, 4.0, 5.0],
    }
    for name, bad in cases.items():
        with pytest.raises(MessageError) as e:
            codec.decode("layer", msgpack.packb(dict(good, features=bad)))
        assert e.value.field == "features", name


def test_random_bytes_never_escape_as_anything_but_message_error() -> None:
    rng = np.random.default_rng(1)
    good = codec.encode("scan", valid("scan"))
    for i in range(300):
        n = int(rng.integers(0, 200))
        blobs = [os.urandom(n), bytes(rng.integers(0, 256, n, dtype=np.uint8))]
        # Corrupt a valid message too: flips deep inside structure reach the field checks.
        flipped = bytearray(good)
        for j in rng.integers(0, len(good), 1 + i % 4):
            flipped[j] ^= 0xFF
        blobs.append(bytes(flipped))
        blobs.append(good[: int(rng.integers(0, len(good)))])
        for blob in blobs:
            try:
                codec.decode("scan", blob)
            except MessageError as e:
                assert e.field
    with pytest.raises(MessageError, match="not a msgpack"):
        codec.decode("scan", b"")
    with pytest.raises(MessageError, match="map"):
        codec.decode("scan", msgpack.packb([1, 2, 3]))
    with pytest.raises(MessageError, match="bytes"):
        codec.decode("scan", "a string")  # type: ignore[arg-type]
