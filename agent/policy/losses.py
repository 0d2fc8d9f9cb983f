"""The paper's training losses: L_q (eq. 8, imitation of the expert's control points) and L_g (eq. 7,
the learned collision row), for the batched outputs of model.py. DMoN's own losses are in dmon.py.

Shapes follow PolicyNet.forward: (B, N, ...) for B graphs of N drones; `agent_mask` (B, N) marks the
drones that exist (padding drones of smaller teams contribute nothing).
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def _agents(x: torch.Tensor, agent_mask: torch.Tensor | None) -> torch.Tensor:
    return torch.ones(x.shape[:2], dtype=torch.bool, device=x.device) if agent_mask is None else agent_mask


def trajectory_loss(
    q: torch.Tensor,
    q_expert: torch.Tensor,
    agent_mask: torch.Tensor | None = None,
    point_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """eq. (8): L_q = sum over drones of ||q_i - q_i^expert||^2 / 30, averaged over the B graphs.

    q is the network's q* (first epochs) or the QP layer's output (later epochs); both (B, N, 30),
    axis-major. `point_weights` (10,) weighs each control point's squared error (the same on every
    axis) in a weighted mean over the 30 numbers: all ones is eq. (8); zero on the three pinned points
    ignores what the projection overwrites anyway.
    """
    err = (q - q_expert).square()
    if point_weights is None:
        per_drone = err.sum(-1) / q.shape[-1]
    else:
        n_points = point_weights.shape[0]
        weighted = err.reshape(*err.shape[:-1], -1, n_points) * point_weights
        per_drone = weighted.sum((-2, -1)) / (point_weights.sum() * (q.shape[-1] // n_points))
    return (per_drone * _agents(q, agent_mask)).sum(-1).mean()


def collision_loss(
    g: torch.Tensor,
    q_samples: torch.Tensor,
    safe: torch.Tensor,
    sample_mask: torch.Tensor | None = None,
    agent_mask: torch.Tensor | None = None,
    per_sample: bool = False,
) -> torch.Tensor:
    """eq. (7), read as a sum (this project's reading): for each drone, softplus(g^T q^) over its safe
    random trajectories plus softplus(-g^T q^) over its unsafe ones, so that g^T q < 0 exactly on the
    safe set (Definition 1). Summed over drones and samples, averaged over the B graphs.

    g (B, N, 30); q_samples (B, N, S, 30) random ego-frame trajectories; safe (B, N, S) bool labels;
    sample_mask (B, N, S) marks real samples when drones have different numbers of them.
    `per_sample`: the mean over every labelled (drone, sample) pair instead of the sum (the sum
    grows with K and the swarm's size and then outweighs L_q by two orders of magnitude).
    """
    score = (g.unsqueeze(-2) * q_samples).sum(-1)  # g^T q^, (B, N, S)
    loss = F.softplus(torch.where(safe, score, -score))
    weight = _agents(g, agent_mask).unsqueeze(-1).to(loss.dtype).expand_as(loss)
    if sample_mask is not None:
        weight = weight * sample_mask
    if per_sample:
        return (loss * weight).sum() / weight.sum().clamp_min(1.0)
    return (loss * weight).sum((-2, -1)).mean()
