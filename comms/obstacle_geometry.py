"""Analytic geometry of the world's obstacles: signed distances to spheres, capped cylinders and
boxes, and the trefoil-knot motion of dynamic obstacles. It is what a scenario file's obstacles and the
obstacles message (`comms.messages.MotionColumn`) describe, so it stands beside them: numpy only, no
MuJoCo; the scenario generators (density), the collision checker and the privileged expert all share
these formulas.
"""

from __future__ import annotations

import functools

import numpy as np

from comms.messages import MotionColumn, MotionKind

# ---------------------------------------------------------------------------------------------
# Signed distances (negative inside), vectorised over points (n, 3)
# ---------------------------------------------------------------------------------------------


def sphere_sdf(points: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """Signed distance from each point (n, 3) to a sphere's surface: (n,)."""
    return np.linalg.norm(np.asarray(points, dtype=float) - center, axis=-1) - radius


def cylinder_sdf(
    points: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float, half_length: float
) -> np.ndarray:
    """Signed distance to a capped (flat-ended) cylinder, MuJoCo's `cylinder` geom: (n,).
    `axis` must be a unit vector."""
    rel = np.asarray(points, dtype=float) - center
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=-1)
    dr = radial - radius
    dz = np.abs(along) - half_length
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    inside = np.minimum(np.maximum(dr, dz), 0.0)
    return outside + inside


def box_sdf(points: np.ndarray, center: np.ndarray, half_size: np.ndarray) -> np.ndarray:
    """Signed distance to an axis-aligned box: (n,)."""
    q = np.abs(np.asarray(points, dtype=float) - center) - half_size
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def shape_sdf(
    points: np.ndarray,
    shape: str,
    center: np.ndarray,
    *,
    radius: float | None = None,
    half_length: float | None = None,
    axis: np.ndarray | None = None,
    half_size: np.ndarray | None = None,
) -> np.ndarray:
    """Dispatch on the shape name used in scenario files (sphere / cylinder / box)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    center = np.asarray(center, dtype=float)
    if shape == "sphere":
        return sphere_sdf(points, center, float(radius))
    if shape == "cylinder":
        return cylinder_sdf(points, center, np.asarray(axis, dtype=float), float(radius), float(half_length))
    if shape == "box":
        return box_sdf(points, center, np.asarray(half_size, dtype=float))
    raise ValueError(f"unknown shape {shape!r}")


def shape_bounding_radius(
    shape: str,
    *,
    radius: float | None = None,
    half_length: float | None = None,
    half_size: np.ndarray | None = None,
) -> float:
    """Radius of the smallest centred sphere enclosing the shape (for cheap culling)."""
    if shape == "sphere":
        return float(radius)
    if shape == "cylinder":
        return float(np.hypot(radius, half_length))
    if shape == "box":
        return float(np.linalg.norm(half_size))
    raise ValueError(f"unknown shape {shape!r}")


# ---------------------------------------------------------------------------------------------
# Trefoil knot motion
# ---------------------------------------------------------------------------------------------
# The unit knot is p(s) = (sin s + 2 sin 2s, cos s - 2 cos 2s, -sin 3s), s in [0, 2 pi). We centre its
# bounding box on the obstacle's `center` and scale it so that its largest extent equals `width`; the
# parameter advances at a constant rate chosen so that the *largest* speed along the loop equals
# `speed` (so `speed` is a cap the obstacle reaches, never exceeds).


def _unit_knot(s: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(s) + 2 * np.sin(2 * s), np.cos(s) - 2 * np.cos(2 * s), -np.sin(3 * s)], axis=-1)


def _unit_knot_derivative(s: np.ndarray) -> np.ndarray:
    return np.stack(
        [np.cos(s) + 4 * np.cos(2 * s), -np.sin(s) + 4 * np.sin(2 * s), -3 * np.cos(3 * s)], axis=-1
    )


@functools.cache
def _knot_constants() -> tuple[np.ndarray, float, float, float]:
    """(bounding-box centre, largest extent, largest |dp/ds|, largest |p - centre|) of the unit
    knot, from a dense sampling (exact to ~1e-9, far below anything physical)."""
    s = np.linspace(0.0, 2 * np.pi, 100_001)
    p = _unit_knot(s)
    lo, hi = p.min(axis=0), p.max(axis=0)
    box_centre = 0.5 * (lo + hi)
    extent = float((hi - lo).max())
    max_rate = float(np.linalg.norm(_unit_knot_derivative(s), axis=-1).max())
    reach = float(np.linalg.norm(p - box_centre, axis=-1).max())
    return box_centre, extent, max_rate, reach


def trefoil_reach(width: float) -> float:
    """Largest distance of a trefoil of the given width from its centre (m)."""
    _, extent, _, reach = _knot_constants()
    return reach * width / extent


def trefoil_angular_rate(width: float | np.ndarray, speed: float | np.ndarray) -> float | np.ndarray:
    """Rate of the knot parameter (rad/s) at which the largest speed along the loop is `speed`."""
    _, extent, max_rate, _ = _knot_constants()
    return speed / (max_rate * width / extent)


def trefoil_offset(
    width: float | np.ndarray, speed: float | np.ndarray, phase: float | np.ndarray, t: float | np.ndarray
) -> np.ndarray:
    """Offset from the knot centre at time(s) t. The four arguments broadcast together (e.g. one
    obstacle per column, one time per row); the result adds a trailing axis of 3: (3,) for scalars."""
    box_centre, extent, _, _ = _knot_constants()
    s = phase + trefoil_angular_rate(width, speed) * np.asarray(t, dtype=float)
    return (_unit_knot(s) - box_centre) * (np.asarray(width, dtype=float) / extent)[..., None]


def trefoil_velocity(
    width: float | np.ndarray, speed: float | np.ndarray, phase: float | np.ndarray, t: float | np.ndarray
) -> np.ndarray:
    """Velocity (m/s) along the knot at time(s) t, broadcasting as `trefoil_offset`."""
    _, extent, _, _ = _knot_constants()
    rate = trefoil_angular_rate(width, speed)
    s = phase + rate * np.asarray(t, dtype=float)
    return _unit_knot_derivative(s) * (np.asarray(width, dtype=float) / extent * rate)[..., None]


def motion_positions(motion: np.ndarray, t: float) -> np.ndarray:
    """Obstacle centres at time t from the `motion` array of the obstacles message (K, 7), columns
    `comms.messages.MotionColumn`: the base for a static obstacle, base + trefoil offset for a moving
    one. The expert's way to predict where obstacles will be."""
    motion = np.atleast_2d(np.asarray(motion, dtype=float))
    base = motion[:, [MotionColumn.BASE_X, MotionColumn.BASE_Y, MotionColumn.BASE_Z]].copy()
    moving = motion[:, MotionColumn.CODE] == int(MotionKind.TREFOIL)
    if moving.any():
        m = motion[moving]
        base[moving] += trefoil_offset(
            m[:, MotionColumn.WIDTH], m[:, MotionColumn.SPEED], m[:, MotionColumn.PHASE], t
        )
    return base
