"""The imitation data set (paper, Sec. TRAINING): one file per expert mission, written by
`launch/collect.py`, read by training.

A sample is one drone at one tick (15 Hz): what it sensed (its scan: world-frame offsets from its
centre, as on `swarm/<id>/scan`), its state and goal (world frame), the expert's trajectory from
that instant (`q`, axis-major, ego frame: the label of eq. 8) and K random feasible trajectories
from the same state with their Definition 1 labels against that tick's joint point cloud (eq. 7).
Neighbours are the other samples of the same tick within the sensing range.

File: `mission-<seed>.npz` (numpy's format, no pickles), written once and atomically. Arrays, S
samples, M points in all:

| name | shape, dtype | what |
| --- | --- | --- |
| meta | () str | JSON: format version, scenario, seed, agents, limits, horizon, radius, range, |
| | | margins, K, the mission's outcome |
| tick, agent | (S,) int32 | the sample's tick and drone |
| t | (S,) float64 | sim time (s) |
| position, velocity, acceleration, goal | (S, 3) float64 | world frame |
| quaternion | (S, 4) float64 | w, x, y, z |
| q | (S, 30) float64 | the expert's trajectory from now, ego frame |
| status | (S,) str | the expert's plan status (ok, previous, braking, ...) |
| point_offsets | (S + 1,) int64 | sample k's points are points[point_offsets[k]:point_offsets[k + 1]] |
| points | (M, 3) float32 | the scans, concatenated |
| random_q | (S, K, 30) float32 | random feasible trajectories from the sample's state, ego frame |
| random_safe | (S, K) bool | Definition 1: in the safe set of the joint cloud |
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.policy.files import write_atomically
from comms.trajectory import Q_SIZE

FORMAT_VERSION = 1

_VECTORS = {"position": 3, "velocity": 3, "acceleration": 3, "goal": 3, "quaternion": 4, "q": Q_SIZE}
# Every per-sample array in a file, beside `point_offsets` (derived from the points) and `meta`.
_FIELDS = (
    "tick",
    "agent",
    "t",
    "position",
    "velocity",
    "acceleration",
    "quaternion",
    "goal",
    "q",
    "status",
    "points",
    "random_q",
    "random_safe",
)


class DatasetError(ValueError):
    """A mission file that is missing, of another format version, or malformed; says which field."""


@dataclass(frozen=True, eq=False)
class MissionData:
    """One mission's samples (arrays as in the module's table)."""

    meta: dict[str, Any]
    tick: np.ndarray
    agent: np.ndarray
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    quaternion: np.ndarray
    goal: np.ndarray
    q: np.ndarray
    status: np.ndarray
    point_offsets: np.ndarray
    points: np.ndarray
    random_q: np.ndarray
    random_safe: np.ndarray

    def __len__(self) -> int:
        return len(self.tick)

    def scan(self, k: int) -> np.ndarray:
        """Sample k's points (m, 3) float32."""
        return self.points[self.point_offsets[k] : self.point_offsets[k + 1]]

    def validate(self, where: str = "mission") -> None:
        """Raise DatasetError naming the first field that does not fit the format."""
        n = len(self.tick)
        k = self.random_q.shape[1] if self.random_q.ndim == 3 else -1

        def check(name: str, ok: bool, expected: str) -> None:
            if not ok:
                value = getattr(self, name)
                got = f"shape {value.shape}, dtype {value.dtype}" if isinstance(value, np.ndarray) else value
                raise DatasetError(f"{where}: field {name!r}: expected {expected}, got {got}")

        version = self.meta.get("format_version")
        check(
            "meta", version == FORMAT_VERSION, f"format_version {FORMAT_VERSION} (this code), got {version}"
        )
        for name in ("tick", "agent", "t"):
            check(name, getattr(self, name).shape == (n,), f"shape ({n},)")
        for name, width in _VECTORS.items():
            value = getattr(self, name)
            check(
                name, value.shape == (n, width) and bool(np.all(np.isfinite(value))), f"finite ({n}, {width})"
            )
        check("status", self.status.shape == (n,), f"shape ({n},)")
        offsets = self.point_offsets
        check(
            "point_offsets",
            offsets.shape == (n + 1,) and offsets[0] == 0 and bool(np.all(np.diff(offsets) >= 0)),
            f"({n + 1},) non-decreasing from 0",
        )
        check(
            "points",
            self.points.shape == (int(offsets[-1]), 3) and self.points.dtype == np.float32,
            f"float32 ({int(offsets[-1])}, 3)",
        )
        check(
            "random_q", self.random_q.ndim == 3 and self.random_q.shape[::2] == (n, Q_SIZE), f"({n}, K, 30)"
        )
        check(
            "random_safe",
            self.random_safe.shape == (n, k) and self.random_safe.dtype == bool,
            f"bool ({n}, {k})",
        )


@dataclass
class MissionRecorder:
    """Accumulates samples tick by tick; `finish` makes the MissionData."""

    meta: dict[str, Any]
    _rows: dict[str, list] = field(default_factory=lambda: {name: [] for name in _FIELDS})

    def add(
        self,
        tick: int,
        agent: int,
        t: float,
        state: dict[str, np.ndarray],
        points: np.ndarray,
        q: np.ndarray,
        status: str,
        random_q: np.ndarray,
        random_safe: np.ndarray,
    ) -> None:
        """One sample; `state` holds position, velocity, acceleration, quaternion and goal."""
        rows = self._rows
        rows["tick"].append(tick)
        rows["agent"].append(agent)
        rows["t"].append(t)
        for name in ("position", "velocity", "acceleration", "quaternion", "goal"):
            rows[name].append(np.asarray(state[name], dtype=float))
        rows["q"].append(np.asarray(q, dtype=float))
        rows["status"].append(status)
        rows["points"].append(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        rows["random_q"].append(np.asarray(random_q, dtype=np.float32))
        rows["random_safe"].append(np.asarray(random_safe, dtype=bool))

    def __len__(self) -> int:
        return len(self._rows["tick"])

    def finish(self, **meta: Any) -> MissionData:
        rows = self._rows
        n = len(self)
        k = int(self.meta.get("random_per_sample", 0))
        counts = [len(p) for p in rows["points"]]
        data = MissionData(
            meta={**self.meta, **meta, "format_version": FORMAT_VERSION, "samples": n},
            tick=np.array(rows["tick"], dtype=np.int32),
            agent=np.array(rows["agent"], dtype=np.int32),
            t=np.array(rows["t"], dtype=float),
            **{name: np.array(rows[name], dtype=float).reshape(n, width) for name, width in _VECTORS.items()},
            status=np.array(rows["status"], dtype=str),
            point_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            points=np.concatenate(rows["points"] + [np.zeros((0, 3), np.float32)]),
            random_q=np.array(rows["random_q"], dtype=np.float32).reshape(n, k, Q_SIZE),
            random_safe=np.array(rows["random_safe"], dtype=bool).reshape(n, k),
        )
        data.validate()
        return data


def save_mission(path: str | Path, data: MissionData) -> Path:
    """Write `data` to `path` (.npz) atomically: a reader never sees half a file."""
    path = Path(path)
    data.validate(str(path))
    arrays = {name: getattr(data, name) for name in (*_FIELDS, "point_offsets")}
    arrays["meta"] = np.array(json.dumps(data.meta, sort_keys=True))
    write_atomically(path, lambda f: np.savez(f, **arrays))
    return path


def load_mission(path: str | Path) -> MissionData:
    """Read and validate a mission file; DatasetError names the file and the field on any mismatch."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such mission file") from None
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: not a readable .npz mission file ({err})") from None
    missing = [name for name in (*_FIELDS, "point_offsets", "meta") if name not in arrays]
    if missing:
        raise DatasetError(f"{path}: missing fields {missing}")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: field 'meta': not JSON ({err})") from None
    data = MissionData(meta=meta, **{name: arrays[name] for name in (*_FIELDS, "point_offsets")})
    data.validate(str(path))
    return data
