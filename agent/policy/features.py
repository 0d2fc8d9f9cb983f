"""Network inputs of the paper's "Neural Network Input Features", from one drone's scan and state.

Turns a LiDAR scan plus the drone's velocity, desired acceleration, quaternion and goal into the
fixed-size tensors PolicyNet reads (model.py); the agent node and the training loader both call it.

Frames. The world publishes scan points as *world-frame offsets* from the drone (docs/architecture.md, key
`swarm/<id>/scan`): p_world - r_i, in world axes. The paper's step "transformed into the world frame
using quat_i" maps body-frame LiDAR returns into world axes, p = Rot(quat_i) p_body; for our scans
the world's ray caster has already done it, so by default no rotation is applied here (rotating
again would apply the attitude twice). Pass `points_frame="body"` for a sensor that reports in the
body frame: the points are then rotated by Rot(quat_i) (body -> world). The "drone frame" of the
goal and of the planned q is the ego frame: world axes, origin at the drone (q is later shifted by
r_i(t) only, never rotated), so every input shares world axes and the attitude enters the network
only as the 4 quaternion numbers.

The goal feature points at the goal itself (projected onto the sensing sphere: the paper's) or, with
PolicyConfig.goal_source "scan_guide", at agent/scan_guide.py's local goal around the scan's returns.
That guide has a memory (its hysteresis), so it runs over one drone's ticks in order: `goal_targets`
for training, a ScanGuide per drone in the runtime (agent/policy/runtime.py); both feed
build_observation the point the feature is to show.

Quaternions are scalar-first (w, x, y, z), body -> world, as MuJoCo writes them; they are
normalised and sign-canonicalised (w >= 0) since q and -q are the same attitude.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike

from agent.policy.config import STATE_SIZE, PolicyConfig
from agent.scan_guide import guide_for


@dataclass(frozen=True)
class Observation:
    """One drone's network input.

    points: (n_points, 3) float32, scan / R (unit sphere). Slots past the valid ones hold zeros and
        have mask False: the network treats them as absent (masked max-pool, zero DMoN assignment,
        zero saliency), so the zeros are never read as a point at the drone's centre.
    mask: (n_points,) bool, True for a real point. An empty scan is all padding, mask all False.
    state: (13,) float32 = [goal / R (3), velocity / v_max (3), acceleration / a_max (3), quat (4)].
    n_dropped: non-finite points removed. n_truncated: finite points beyond n_points left out (the
        farthest ones: near points matter most for the first part of the trajectory).
    """

    points: torch.Tensor
    mask: torch.Tensor
    state: torch.Tensor
    n_dropped: int = 0
    n_truncated: int = 0

    @property
    def n_valid(self) -> int:
        return int(self.mask.sum())


def _vector(name: str, value: ArrayLike, size: int) -> np.ndarray:
    out = np.asarray(value, dtype=np.float64).reshape(-1)
    if out.shape != (size,):
        raise ValueError(f"{name} must have {size} numbers, got shape {np.shape(value)}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def canonical_quaternion(quaternion: ArrayLike) -> np.ndarray:
    """Unit (w, x, y, z) with w >= 0. A zero quaternion is an error, not identity."""
    q = _vector("quaternion", quaternion, 4)
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ValueError(f"quaternion has zero norm: {q}")
    q = q / norm
    return -q if q[0] < 0 else q


def quaternion_to_matrix(quaternion: ArrayLike) -> np.ndarray:
    """Rotation matrix (3, 3) of a scalar-first quaternion: v_world = M @ v_body."""
    w, x, y, z = canonical_quaternion(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def goal_feature(goal_rel: ArrayLike, radius: float) -> np.ndarray:
    """Goal offset (world axes) projected onto the sensing sphere when farther than R, then / R."""
    goal = _vector("goal_rel", goal_rel, 3)
    dist = float(np.linalg.norm(goal))
    if dist > radius:
        goal = goal * (radius / dist)
    return goal / radius


def state_vector(
    velocity: ArrayLike,
    acceleration: ArrayLike,
    quaternion: ArrayLike,
    goal_rel: ArrayLike,
    config: PolicyConfig,
) -> np.ndarray:
    """The 13 localisation numbers, in the order [goal, velocity, acceleration, quaternion]."""
    return np.concatenate(
        [
            goal_feature(goal_rel, config.R),
            _vector("velocity", velocity, 3) / np.asarray(config.v_max),
            _vector("acceleration", acceleration, 3) / np.asarray(config.a_max),
            canonical_quaternion(quaternion),
        ]
    )


class PresentInputs(NamedTuple):
    """build_observation's numbers without the padding: what the runtime feeds the network."""

    points: np.ndarray  # (n, 3) float32, n <= n_points: the present points / R, in slot order
    state: np.ndarray  # (13,) float32
    n_dropped: int
    n_truncated: int


def present_inputs(
    scan_points: ArrayLike,
    velocity: ArrayLike,
    acceleration: ArrayLike,
    quaternion: ArrayLike,
    goal_rel: ArrayLike,
    config: PolicyConfig,
    points_frame: Literal["world", "body"] = "world",
) -> PresentInputs:
    """build_observation's points (the present ones only, no padded slots) and state: the same
    numbers, bit for bit, without the n_points-slot arrays."""
    pts = np.asarray(scan_points, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"scan_points must have shape (m, 3), got {pts.shape}")
    finite = np.isfinite(pts).all(axis=1)
    n_dropped = int(pts.shape[0] - np.count_nonzero(finite))
    if n_dropped:  # the common all-finite scan skips a copy
        pts = pts[finite]
    if points_frame == "body":
        pts = pts @ quaternion_to_matrix(quaternion).T
    elif points_frame != "world":
        raise ValueError(f"points_frame must be 'world' or 'body', got {points_frame!r}")
    n_truncated = 0
    if pts.shape[0] > config.n_points:
        n_truncated = pts.shape[0] - config.n_points
        # Stable sort: among equal distances the scan order decides, so the result is reproducible.
        keep = np.argsort(np.einsum("ij,ij->i", pts, pts), kind="stable")[: config.n_points]
        pts = pts[np.sort(keep)]
    points = np.empty((pts.shape[0], 3), dtype=np.float32)
    np.multiply(pts, 1.0 / config.R, out=points, casting="same_kind")
    state = state_vector(velocity, acceleration, quaternion, goal_rel, config).astype(np.float32)
    assert state.shape == (STATE_SIZE,)
    return PresentInputs(points, state, n_dropped, n_truncated)


def build_observation(
    scan_points: ArrayLike,
    velocity: ArrayLike,
    acceleration: ArrayLike,
    quaternion: ArrayLike,
    goal_rel: ArrayLike,
    config: PolicyConfig,
    points_frame: Literal["world", "body"] = "world",
) -> Observation:
    """Features of one drone at one tick (see the module docstring for frames and units)."""
    present = present_inputs(scan_points, velocity, acceleration, quaternion, goal_rel, config, points_frame)
    n = present.points.shape[0]
    points = np.zeros((config.n_points, 3), dtype=np.float32)
    points[:n] = present.points
    mask = np.zeros(config.n_points, dtype=bool)
    mask[:n] = True
    return Observation(
        points=torch.from_numpy(points),
        mask=torch.from_numpy(mask),
        state=torch.from_numpy(present.state),
        n_dropped=present.n_dropped,
        n_truncated=present.n_truncated,
    )


def goal_targets(scans: Sequence[np.ndarray], goals_rel: np.ndarray, config: PolicyConfig) -> np.ndarray:
    """(S, 3) what the goal feature shows for one drone's samples, in tick order: goal - position
    ("straight"; build_observation projects it onto the R-sphere) or the scan guide's aim (its
    direction at the full reach, ScanGuide.aim),
    the guide carrying its memory from one sample to the next as the runtime's does."""
    goals_rel = np.asarray(goals_rel, float).reshape(-1, 3)
    guide = guide_for(
        config.goal_source,
        config.R,
        clearance_m=config.guide_clearance_m,
        narrow_clearances_m=config.guide_narrow_m,
    )
    if guide is None:
        return goals_rel.copy()
    return np.array([guide.aim(points, goal) for points, goal in zip(scans, goals_rel, strict=True)]).reshape(
        -1, 3
    )


def stack_observations(observations: Sequence[Sequence[Observation]]) -> tuple[torch.Tensor, ...]:
    """B graphs of N drones each -> (points (B, N, m, 3), mask (B, N, m), state (B, N, 13)), the
    batched inputs of PolicyNet.forward."""
    if not observations or not observations[0]:
        raise ValueError("need at least one graph with at least one drone")
    n = len(observations[0])
    if any(len(graph) != n for graph in observations):
        raise ValueError(
            "every graph in a batch must have the same number of drones (pad with isolated ones)"
        )
    points = torch.stack([torch.stack([o.points for o in graph]) for graph in observations])
    mask = torch.stack([torch.stack([o.mask for o in graph]) for graph in observations])
    state = torch.stack([torch.stack([o.state for o in graph]) for graph in observations])
    return points, mask, state
