"""DMoN soft clustering (Tsitsulin et al., "Graph Clustering with Graph Neural Networks", JMLR 2023)
of PointNet's per-point features into 51 clusters, and its training losses.

The trajectory branch of model.py reads the 51 cluster values; training adds `dmon_losses` (spectral
modularity + collapse regulariser) computed over a binary radius graph of the points.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

# Clusters' soft sizes are floored at this before dividing: a cluster with (almost) no mass then
# pools to ~0 instead of 0/0.
_MIN_CLUSTER_SIZE = 1e-6


class DMoNOutput(NamedTuple):
    values: torch.Tensor  # (..., k): one number per cluster, the trajectory branch's input
    assignments: torch.Tensor  # (..., m, k): soft assignments C, rows sum to 1, 0 for absent points


class DMoNPooling(nn.Module):
    """Soft assignment C = softmax(X W_c + b_c) of each point to k clusters, then one value per cluster.

    What the 51 "cluster values" are: DMoN pools each cluster's features as the assignment-weighted
    mean X'_j = sum_i C_ij x_i / sum_i C_ij (256 numbers per cluster); a learned readout shared by
    all clusters turns each pooled feature into one number, v_j = SELU(w^T X'_j + b) (DMoN's SELU
    on pooled features). The 51 v_j, with goal (3), velocity (3), desired acceleration (3) and
    quaternion (4), are the 64 numbers entering the trajectory branch.

    Since the readout is linear before the SELU, w^T X'_j = sum_i C_ij (w^T x_i) / sum_i C_ij: the
    code multiplies by w first (m x 256 -> m) and never forms the 51 x 256 pooled matrix, which is
    the same number and saves one 51 x m x 256 product per plan.

    The assignment reads only each point's own features (a pointwise softmax); the proximity graph
    enters through the training losses, which shape the features. Hence inference never builds the
    m x m graph. (DMoN's original puts a GCN before the softmax; here PointNet is the feature
    network and the graph acts only on the objective.)
    """

    def __init__(self, in_dim: int = 256, n_clusters: int = 51) -> None:
        super().__init__()
        self.n_clusters = n_clusters
        self.assign = nn.Linear(in_dim, n_clusters)
        self.readout = nn.Linear(in_dim, 1)

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> DMoNOutput:
        """features (..., m, F); mask (..., m) bool or None (every point present)."""
        # One GEMM for the assignment logits and the readout scalar (k + 1 output columns).
        weight = torch.cat([self.assign.weight, self.readout.weight], dim=0)
        bias = torch.cat([self.assign.bias, self.readout.bias.new_zeros(1)])
        out = F.linear(features, weight, bias)
        logits, scalar = out[..., : self.n_clusters], out[..., self.n_clusters]
        assignments = torch.softmax(logits, dim=-1)
        if mask is not None:
            assignments = assignments * mask.unsqueeze(-1).to(assignments.dtype)
            scalar = scalar * mask.to(scalar.dtype)
        sizes = assignments.sum(dim=-2).clamp_min(_MIN_CLUSTER_SIZE)
        pooled = (scalar.unsqueeze(-2) @ assignments).squeeze(-2)
        values = F.selu(pooled / sizes + self.readout.bias)
        return DMoNOutput(values, assignments)

    def forward_packed(
        self, features: torch.Tensor, cloud: torch.Tensor, n_clouds: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """forward over clouds packed point by point: features (P, F), cloud id (P,) -> values
        (n_clouds, k) and per-point assignments (P, k)."""
        weight = torch.cat([self.assign.weight, self.readout.weight], dim=0)
        bias = torch.cat([self.assign.bias, self.readout.bias.new_zeros(1)])
        out = F.linear(features, weight, bias)
        logits, scalar = out[:, : self.n_clusters], out[:, self.n_clusters]
        assignments = torch.softmax(logits, dim=-1)
        k = self.n_clusters
        sizes = assignments.new_zeros(n_clouds, k).index_add(0, cloud, assignments)
        pooled = assignments.new_zeros(n_clouds, k).index_add(0, cloud, scalar.unsqueeze(-1) * assignments)
        values = F.selu(pooled / sizes.clamp_min(_MIN_CLUSTER_SIZE) + self.readout.bias)
        return values, assignments

    def pooled_features(self, features: torch.Tensor, assignments: torch.Tensor) -> torch.Tensor:
        """The per-cluster mean features X' (..., k, F), for analysis (the network never needs them)."""
        sizes = assignments.sum(dim=-2).clamp_min(_MIN_CLUSTER_SIZE)
        return (assignments.transpose(-1, -2) @ features) / sizes.unsqueeze(-1)


def proximity_graph(points: torch.Tensor, mask: torch.Tensor, radius: float) -> torch.Tensor:
    """Binary radius graph of each cloud: edges i -> j (both directions, no self loops) between present
    points closer than `radius`.

    points (b, m, 3), mask (b, m). Returns edge_index (2, E) over the flattened node ids b * m + i.
    Built with torch.cdist one cloud at a time, so memory is one m x m matrix (pyg-lib's
    radius_graph is not available here).
    """
    if points.dim() != 3 or points.shape[-1] != 3 or mask.shape != points.shape[:2]:
        raise ValueError(
            f"need points (b, m, 3) and mask (b, m), got {tuple(points.shape)}, {tuple(mask.shape)}"
        )
    b, m, _ = points.shape
    edges = []
    with torch.no_grad():
        for g in range(b):
            # Only the present points: a scan fills a third of its 1500 slots, so this is ~10x less work.
            present = mask[g].nonzero(as_tuple=True)[0]
            pts = points[g, present]
            close = torch.cdist(pts, pts) <= radius
            close.fill_diagonal_(False)
            src, dst = close.nonzero(as_tuple=True)  # row-major, and `present` is increasing
            edges.append(torch.stack([present[src] + g * m, present[dst] + g * m]))
    return torch.cat(edges, dim=1) if edges else torch.zeros(2, 0, dtype=torch.long)


def spectral_loss(assignments: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """DMoN's spectral modularity loss per cloud, -Tr(C^T B C) / 2|E| with B = A - d d^T / 2|E|.

    assignments (b, m, k) (zero rows for absent points); edge_index (2, E) from proximity_graph.
    Returns (b,); a cloud without edges has loss 0 (modularity is undefined there). Sparse: the
    trace is a sum over edges of <C_i, C_j>, so no m x m matrix is formed.
    """
    b, m, k = assignments.shape
    flat = assignments.reshape(b * m, k)
    src, dst = edge_index
    graph = src // m
    two_e = torch.bincount(graph, minlength=b).to(flat.dtype)  # directed count = 2 |E| per cloud
    trace = torch.zeros(b, dtype=flat.dtype, device=flat.device)
    trace = trace.index_add(0, graph, (flat[src] * flat[dst]).sum(-1))
    degree = torch.bincount(src, minlength=b * m).to(flat.dtype).reshape(b, m)
    cd = (degree.unsqueeze(-2) @ assignments).squeeze(-2)  # C^T d, (b, k)
    denom = two_e.clamp_min(1.0)
    loss = -(trace - (cd * cd).sum(-1) / denom) / denom
    return torch.where(two_e > 0, loss, torch.zeros_like(loss))


def collapse_loss(assignments: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """DMoN's collapse regulariser per cloud, sqrt(k) / n * ||sum_i C_i||_2 - 1, over the n present
    points: 0 for perfectly balanced clusters, sqrt(k) - 1 when every point falls in one. (b,), 0
    for an empty cloud."""
    k = assignments.shape[-1]
    n = mask.sum(-1).to(assignments.dtype)
    norm = assignments.sum(-2).norm(dim=-1)
    loss = norm / n.clamp_min(1.0) * k**0.5 - 1.0
    return torch.where(n > 0, loss, torch.zeros_like(loss))


class DMoNLosses(NamedTuple):
    spectral: torch.Tensor  # scalar, mean over clouds
    collapse: torch.Tensor  # scalar, mean over clouds

    def total(self, collapse_weight: float = 0.1) -> torch.Tensor:
        """spectral + weight * collapse; 0.1 is the DMoN reference implementation's default."""
        return self.spectral + collapse_weight * self.collapse


def dmon_losses(
    assignments: torch.Tensor, points: torch.Tensor, mask: torch.Tensor, radius: float
) -> DMoNLosses:
    """Both DMoN losses for clouds of any leading shape: assignments (..., m, k), points (..., m, 3)
    in units of R, mask (..., m); radius in units of R (PolicyConfig.dmon_graph_radius)."""
    m, k = assignments.shape[-2:]
    c = assignments.reshape(-1, m, k)
    p = points.reshape(-1, m, 3)
    msk = mask.reshape(-1, m)
    edge_index = proximity_graph(p, msk, radius)
    return DMoNLosses(spectral_loss(c, edge_index).mean(), collapse_loss(c, msk).mean())
