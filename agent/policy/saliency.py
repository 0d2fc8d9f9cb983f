"""PointBackProp (the paper's Algorithm 1): a gradient-free per-point saliency map from PointNet's
intermediate features, in the spirit of VisualBackProp; and a PNG rendering of it per drone.

Reads the block outputs that pointnet.py returns; used by monitors and evaluation plots, and cheap
enough to run online (benchmarks.py measures it against a plan).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from agent.policy.model import PolicyNet
from agent.policy.pointnet import PointNet

# Drone colours in the order drones are drawn (blue and black first, as in the paper's figure).
_DRONE_COLOURS = (
    "tab:blue",
    "black",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
)

# Below this range a map is flat: no point stands out, so every present point gets 1.
_FLAT = 1e-12


def _normalise(s: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Min-max normalise over the present points to [0, 1]; absent points get 0."""
    if s.shape[-1] == 0:
        return s
    if mask is None:
        lo, hi = s.amin(-1, keepdim=True), s.amax(-1, keepdim=True)
    else:
        lo = s.masked_fill(~mask, float("inf")).amin(-1, keepdim=True)
        hi = s.masked_fill(~mask, float("-inf")).amax(-1, keepdim=True)
    span = hi - lo
    flat = ~(span > _FLAT)  # also True for a cloud with no present point (inf - inf = nan)
    out = torch.where(flat, torch.ones_like(s), (s - lo) / torch.where(flat, torch.ones_like(span), span))
    return out if mask is None else out.masked_fill(~mask, 0.0)


@torch.no_grad()
def pointbackprop(intermediates: Sequence[torch.Tensor], mask: torch.Tensor | None = None) -> torch.Tensor:
    """Algorithm 1 on the P block outputs h_1..h_P, each (..., m, C_i); mask (..., m) or None.

    h̄_i is the mean over channels of h_i at each point. s := h̄_P; for i = P-1 .. 1:
    s := h̄_i * s, then min-max normalise s to [0, 1]. Absent points get 0. (With P = 1 the loop is
    empty; s is normalised once so the map still lies in [0, 1].) Returns (..., m).
    """
    if not intermediates:
        raise ValueError("PointBackProp needs at least one intermediate feature map")
    means = [h.mean(dim=-1) for h in intermediates]
    s = means[-1]
    if len(means) == 1:
        return _normalise(s, mask)
    for h in reversed(means[:-1]):
        s = _normalise(h * s, mask)
    return s


@torch.no_grad()
def point_saliency(
    model: PolicyNet | PointNet, points: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Saliency (..., m) of clouds (..., m, 3) (units of R) under a PolicyNet's (or a bare) PointNet."""
    pointnet = model.point_encoder if isinstance(model, PolicyNet) else model
    if not isinstance(pointnet, PointNet):
        raise ValueError(
            f"PointBackProp is defined on PointNet; this policy's point encoder is {type(pointnet).__name__}"
        )
    return pointbackprop(pointnet(points, mask).intermediates, mask)


def scan_saliency(model: PolicyNet, offsets_m: np.ndarray) -> np.ndarray:
    """(m,) saliency of one scan as it travels (offsets from the drone in metres, (m, 3)): the points in
    units of the model's R, as the network reads them."""
    points = np.asarray(offsets_m, dtype=np.float32).reshape(-1, 3) / np.float32(model.config.R)
    return point_saliency(model, torch.from_numpy(points)).numpy()


def render_saliency_png(
    points_by_drone: Mapping[int, ArrayLike] | Sequence[ArrayLike],
    saliency_by_drone: Mapping[int, ArrayLike] | Sequence[ArrayLike],
    path: str | Path,
    title: str | None = None,
) -> Path:
    """3-D scatter of each drone's points (m_i, 3), one colour per drone, alpha = saliency in [0, 1]
    (the paper's figure: transparent points matter less). Writes a PNG, returns its path."""
    # The Agg canvas directly: no pyplot, so no global backend switch and no display needed.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    def items(d: Mapping[int, ArrayLike] | Sequence[ArrayLike]) -> dict[int, np.ndarray]:
        pairs = d.items() if isinstance(d, Mapping) else enumerate(d)
        return {int(k): np.asarray(v, dtype=float) for k, v in pairs}

    pts, sal = items(points_by_drone), items(saliency_by_drone)
    if set(pts) != set(sal):
        raise ValueError(f"points and saliency name different drones: {sorted(pts)} vs {sorted(sal)}")
    fig = Figure(figsize=(6, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    handles = []
    for n, drone in enumerate(sorted(pts)):
        p, s = pts[drone].reshape(-1, 3), sal[drone].reshape(-1)
        if p.shape[0] != s.shape[0]:
            raise ValueError(f"drone {drone}: {p.shape[0]} points but {s.shape[0]} saliency values")
        colour = _DRONE_COLOURS[n % len(_DRONE_COLOURS)]
        rgba = np.tile(to_rgba(colour), (p.shape[0], 1))
        rgba[:, 3] = np.clip(np.nan_to_num(s, nan=0.0), 0.0, 1.0)
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=rgba, s=6, depthshade=False)
        # An opaque proxy for the legend: the first point's alpha may be 0.
        handles.append(Line2D([], [], marker="o", linestyle="", color=colour, label=f"drone {drone}"))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    if handles:
        ax.legend(handles=handles, loc="upper right")
    if title:
        ax.set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
