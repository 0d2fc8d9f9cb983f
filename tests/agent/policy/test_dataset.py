"""The mission file format: round trip, atomic writes, and errors that name the bad field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agent.policy.dataset import FORMAT_VERSION, DatasetError, MissionRecorder, load_mission, save_mission


def recorded(n: int = 5, k: int = 4, seed: int = 0):
    rng = np.random.default_rng(seed)
    rec = MissionRecorder({"scenario": "unit", "seed": seed, "random_per_sample": k})
    for s in range(n):
        state = {name: rng.normal(size=3) for name in ("position", "velocity", "acceleration", "goal")}
        state["quaternion"] = np.array([1.0, 0, 0, 0])
        rec.add(
            tick=s // 2,
            agent=s % 2,
            t=s / 15,
            state=state,
            points=rng.normal(size=(s * 3, 3)),  # sample 0 has no points
            q=rng.normal(size=30),
            status="ok",
            random_q=rng.normal(size=(k, 30)),
            random_safe=rng.random(k) < 0.5,
        )
    return rec.finish(outcome={"success": True})


def test_round_trip(tmp_path):
    data = recorded()
    path = save_mission(tmp_path / "mission-0.npz", data)
    back = load_mission(path)
    assert back.meta["format_version"] == FORMAT_VERSION and back.meta["samples"] == 5
    assert back.meta["outcome"] == {"success": True}
    for name in ("tick", "agent", "t", "position", "q", "points", "point_offsets", "random_q", "random_safe"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert len(back.scan(0)) == 0 and len(back.scan(4)) == 12
    np.testing.assert_array_equal(back.scan(2), data.points[3:9])
    assert list(back.status) == ["ok"] * 5
    assert [p.name for p in tmp_path.iterdir()] == ["mission-0.npz"]  # no temporary left


def test_errors_name_the_file_and_field(tmp_path):
    with pytest.raises(DatasetError, match="no such mission file"):
        load_mission(tmp_path / "absent.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable"):
        load_mission(tmp_path / "junk.npz")

    data = recorded()
    arrays = {name: getattr(data, name) for name in data.__dataclass_fields__ if name != "meta"}
    meta = dict(data.meta)

    def write(name: str, meta: dict = meta, **changes: np.ndarray):
        path = tmp_path / name
        np.savez(path, meta=np.array(json.dumps(meta)), **{**arrays, **changes})
        return path

    with pytest.raises(DatasetError, match="field 'meta'.*format_version"):
        load_mission(write("old.npz", meta={**meta, "format_version": 0}))
    bad_q = arrays["q"].copy()
    bad_q[1, 3] = np.nan
    with pytest.raises(DatasetError, match="field 'q'"):
        load_mission(write("nan.npz", q=bad_q))
    with pytest.raises(DatasetError, match="field 'points'"):
        load_mission(write("points.npz", points=arrays["points"][:-1]))
    with pytest.raises(DatasetError, match="field 'random_safe'"):
        load_mission(write("labels.npz", random_safe=arrays["random_safe"].astype(np.int8)))
    trimmed = {k: v for k, v in arrays.items() if k != "goal"}
    np.savez(tmp_path / "missing.npz", meta=np.array(json.dumps(meta)), **trimmed)
    with pytest.raises(DatasetError, match="missing fields \\['goal'\\]"):
        load_mission(tmp_path / "missing.npz")
