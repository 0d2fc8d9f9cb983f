"""What the 3D view draws, as plain arrays: swarm messages turned into drawables (numpy only, no Rerun, so
it is tested without the optional extra). launch/viewing/swarm_viz.py logs them into Rerun."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from comms import keys
from comms.messages import AgentStatus, EventKind, MotionColumn, MotionKind, ObstacleShape

TRAJ_SAMPLES = 24  # points per drawn trajectory: 7 cubic pieces, smooth enough on screen
TRAIL_CHUNK_TICKS = 45  # 3 s at 15 Hz per piece of a flown path (see PathTrails)

# tab10, as matplotlib and launch/plot.py colour drones, so the two pictures agree.
PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)


def drone_color(agent: int, alpha: int = 255) -> np.ndarray:
    """RGBA (4,) uint8 of a drone: tab10 by id."""
    return np.array([*PALETTE[int(agent) % len(PALETTE)], alpha], dtype=np.uint8)


def scan_points_world(msg: Mapping[str, Any]) -> np.ndarray:
    """(m, 3) float32 world positions of a scan's returns (the message holds offsets from the drone)."""
    points = np.asarray(msg["points"], dtype=np.float64).reshape(-1, 3)
    return (points + np.asarray(msg["position"], dtype=np.float64)[None, :]).astype(np.float32)


def saliency_colors(saliency: np.ndarray) -> np.ndarray:
    """(m, 4) uint8 colours for saliency values in [0, 1]: dark blue (0) through red to yellow (1)."""
    s = np.clip(np.nan_to_num(np.asarray(saliency, dtype=np.float64).reshape(-1), nan=0.0), 0.0, 1.0)
    stops = np.array([[20, 30, 110], [220, 40, 40], [255, 230, 60]], dtype=np.float64)
    x = s * (len(stops) - 1)
    lo = np.minimum(x.astype(int), len(stops) - 2)
    frac = (x - lo)[:, None]
    rgb = stops[lo] * (1 - frac) + stops[lo + 1] * frac
    return np.column_stack([np.round(rgb), np.full(len(s), 255)]).astype(np.uint8)


def sample_trajectory(msg: Mapping[str, Any], samples: int = TRAJ_SAMPLES) -> np.ndarray:
    """(samples, 3) positions along a traj message's clamped cubic B-spline, from t0 to t0 + duration."""
    from comms.trajectory import BSpline  # numpy + scipy: cheap, and the one evaluation the world uses

    cp = np.asarray(msg["control_points"], dtype=np.float64)
    spline = BSpline(horizon=float(msg["duration"]), n_control=cp.shape[0])
    return spline.evaluate(cp, np.linspace(0.0, float(msg["duration"]), samples))


def comm_edges(positions: np.ndarray, statuses: Iterable[str], radius: float) -> np.ndarray:
    """(E, 2) index pairs i < j of flying drones whose centres are within `radius` (m) of each other."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    flying = np.array([str(s) == AgentStatus.FLYING for s in statuses], dtype=bool)
    if len(flying) != len(p):
        raise ValueError(f"{len(p)} positions but {len(flying)} statuses")
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    near = (d <= radius) & flying[:, None] & flying[None, :]
    i, j = np.nonzero(np.triu(near, k=1))
    return np.column_stack([i, j]).astype(np.int64)


def z_to_axis_quaternions(axes: np.ndarray) -> np.ndarray:
    """(K, 4) quaternions (x, y, z, w) rotating +z onto each unit axis (Rerun's cylinders lie along z)."""
    a = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    a = np.where(norm > 1e-12, a / np.where(norm > 1e-12, norm, 1.0), [0.0, 0.0, 1.0])
    z = np.array([0.0, 0.0, 1.0])
    xyz = np.cross(np.broadcast_to(z, a.shape), a)
    w = 1.0 + a @ z
    q = np.column_stack([xyz, w])
    flipped = w < 1e-9  # the axis is -z: any half turn about a horizontal axis
    q[flipped] = [1.0, 0.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass
class ObstacleBatch:
    """Obstacles of one shape, static or moving: what one Rerun archetype draws."""

    shape: str  # "spheres" | "boxes" | "cylinders"
    moving: bool
    index: np.ndarray  # (k,) rows of the obstacles message
    centers: np.ndarray  # (k, 3)
    half_sizes: np.ndarray  # (k, 3): spheres [r, r, r], boxes their half sizes, cylinders [r, r, half_length]
    quaternions: np.ndarray  # (k, 4) xyzw; cylinders only (identity for the others)


_SHAPE_NAMES = {
    ObstacleShape.SPHERE: "spheres",
    ObstacleShape.BOX: "boxes",
    ObstacleShape.CYLINDER: "cylinders",
}


def obstacle_batches(msg: Mapping[str, Any]) -> list[ObstacleBatch]:
    """An obstacles message split by shape and by motion (sizes per comms/messages.py's layout)."""
    shapes = np.asarray(msg["shapes"], dtype=np.int64).reshape(-1)
    if shapes.size == 0:
        return []  # a scene without obstacles (empty-crossing)
    centers = np.asarray(msg["centers"], dtype=np.float64).reshape(-1, 3)
    sizes = np.asarray(msg["sizes"], dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(msg["axes"], dtype=np.float64).reshape(-1, 3)
    motion = np.asarray(msg["motion"], dtype=np.float64).reshape(len(shapes), -1)
    moving = motion[:, MotionColumn.CODE] != MotionKind.STATIC
    out = []
    for code, name in _SHAPE_NAMES.items():
        for is_moving in (False, True):
            idx = np.flatnonzero((shapes == int(code)) & (moving == is_moving))
            if not len(idx):
                continue
            s = sizes[idx]
            if code == ObstacleShape.SPHERE:
                half = np.repeat(s[:, :1], 3, axis=1)
            elif code == ObstacleShape.BOX:
                half = s.copy()
            else:
                half = np.column_stack([s[:, 0], s[:, 0], s[:, 1]])
            quats = (
                z_to_axis_quaternions(axes[idx])
                if code == ObstacleShape.CYLINDER
                else np.tile([0.0, 0.0, 0.0, 1.0], (len(idx), 1))
            )
            out.append(ObstacleBatch(name, is_moving, idx, centers[idx], half, quats))
    return out


def drone_labels(ids: Iterable[int], statuses: Iterable[str]) -> list[str]:
    """'3' for a flying drone, '3 reached' / '3 killed' / ... otherwise."""
    return [
        str(int(i)) if str(s) == AgentStatus.FLYING else f"{int(i)} {s}"
        for i, s in zip(ids, statuses, strict=True)
    ]


EVENT_LEVELS = {
    EventKind.COLLISION: "ERROR",
    EventKind.BREACH: "WARN",
    EventKind.KILLED: "WARN",
    EventKind.LOST: "WARN",
    EventKind.TIMEOUT: "WARN",
    EventKind.REACHED: "INFO",
    EventKind.HUNG: "WARN",
    EventKind.RESUMED: "INFO",
}


def event_text(key: str, msg: Mapping[str, Any]) -> tuple[str, str]:
    """(text, level) of an event message for the text log; the launcher's kill notices say so."""
    who = "launcher" if key == keys.LAUNCH_KILLS else "world"
    partner = f" with {msg['partner']}" if msg.get("partner") else ""
    detail = f": {msg['detail']}" if msg.get("detail") else ""
    text = f"t={float(msg['t']):.2f}s [{who}] drone {msg['agent']} {msg['kind']}{partner}{detail}"
    return text, EVENT_LEVELS.get(str(msg["kind"]), "INFO")


class PathTrails:
    """Each drone's flown path, kept as pieces of `chunk_ticks` poses.

    One growing strip per drone would re-log the whole path every tick (quadratic in the run's length);
    a piece is re-logged only while it grows, then stays as it was, and Rerun shows each entity's
    latest value: the whole path up to the time cursor.
    """

    def __init__(self, chunk_ticks: int = TRAIL_CHUNK_TICKS) -> None:
        if chunk_ticks < 2:
            raise ValueError(f"chunk_ticks must be >= 2, got {chunk_ticks}")
        self.chunk_ticks = chunk_ticks
        self._pieces: dict[int, list[np.ndarray]] = {}  # drone -> current piece's points
        self._index: Counter[int] = Counter()  # drone -> index of its current piece

    def add(self, agent: int, position: np.ndarray) -> tuple[int, np.ndarray]:
        """Append a pose; returns (piece index, that piece's points (n, 3)) to log."""
        piece = self._pieces.setdefault(agent, [])
        if len(piece) >= self.chunk_ticks:
            # The next piece starts at the last point of this one, so the drawn path has no gaps.
            self._index[agent] += 1
            piece[:] = piece[-1:]
        piece.append(np.asarray(position, dtype=np.float32).reshape(3))
        return self._index[agent], np.stack(piece)
