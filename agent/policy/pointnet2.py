"""PointNet++ (Qi et al., 2017), single-scale grouping, for the paper's "PointNet++ with max pooling"
ablation: one set abstraction (farthest-point sampling, ball query, shared MLP, max) then a shared
layer over the centroids; model.py max-pools its output like PointNet's.

Kept small and plain torch (no pyg-lib); it is an ablation, not the deployed planner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def farthest_point_sampling(
    points: torch.Tensor, mask: torch.Tensor, n: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (b, n) of n farthest-point samples of each cloud, starting from its first present point,
    and a (b, n) mask that is False for samples beyond the cloud's number of present points (those
    repeat an earlier sample)."""
    b, m, _ = points.shape
    idx = torch.zeros(b, n, dtype=torch.long, device=points.device)
    valid = torch.arange(n, device=points.device).unsqueeze(0) < mask.sum(-1, keepdim=True)
    if m == 0:
        return idx, valid
    rows = torch.arange(b, device=points.device)
    dist = torch.full((b, m), float("inf"), dtype=points.dtype, device=points.device).masked_fill(~mask, -1.0)
    current = mask.to(torch.int8).argmax(dim=-1)
    for t in range(n):
        idx[:, t] = current
        d = ((points - points[rows, current].unsqueeze(1)) ** 2).sum(-1)
        dist = torch.minimum(dist, d).masked_fill(~mask, -1.0)
        current = dist.argmax(dim=-1)
    return idx, valid


class PointNet2(nn.Module):
    """Set abstraction (n_centroids, radius, n_samples, local MLP widths[:-1]) then a global shared
    layer widths[-1] on [centroid xyz, local feature]. Returns per-centroid features and their mask."""

    def __init__(
        self,
        n_centroids: int = 128,
        radius: float = 0.2,
        n_samples: int = 32,
        widths: Sequence[int] = (64, 128, 256),
    ) -> None:
        super().__init__()
        self.n_centroids, self.radius, self.n_samples = n_centroids, radius, n_samples
        self.local = nn.ModuleList()
        in_dim = 3
        for w in widths[:-1]:
            self.local.append(nn.Linear(in_dim, w))
            in_dim = w
        self.glob = nn.Linear(3 + in_dim, widths[-1])
        self.out_dim = widths[-1]

    def forward(
        self, points: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """points (..., m, 3), mask (..., m) or None -> features (..., c, F), centroid mask (..., c)."""
        lead = points.shape[:-2]
        m = points.shape[-2]
        flat = math.prod(lead)  # not -1: with m = 0 the batch size would be ambiguous
        pts = points.reshape(flat, m, 3)
        msk = (
            torch.ones(flat, m, dtype=torch.bool, device=pts.device)
            if mask is None
            else mask.reshape(flat, m)
        )
        b, c = pts.shape[0], self.n_centroids
        idx, cmask = farthest_point_sampling(pts, msk, c)
        if m == 0:
            return pts.new_zeros(*lead, c, self.out_dim), cmask.reshape(*lead, c)
        rows = torch.arange(b, device=pts.device).unsqueeze(-1)
        centroids = pts[rows, idx]  # (b, c, 3)
        d2 = torch.cdist(centroids, pts).square().masked_fill(~msk.unsqueeze(1), float("inf"))
        k = min(self.n_samples, m)
        dk, ik = d2.topk(k, dim=-1, largest=False)
        # Outside the ball (or absent): reuse the nearest sample, the centroid itself, so max is unchanged.
        ik = torch.where(dk > self.radius**2, ik[..., :1], ik)
        grouped = (pts[rows.unsqueeze(-1), ik] - centroids.unsqueeze(-2)) / self.radius  # (b, c, k, 3)
        x = grouped
        for layer in self.local:
            x = torch.relu(layer(x))
        x = x.amax(dim=-2)
        x = torch.relu(self.glob(torch.cat([centroids, x], dim=-1)))
        return x.reshape(*lead, c, self.out_dim), cmask.reshape(*lead, c)
