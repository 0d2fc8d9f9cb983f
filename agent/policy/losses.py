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
    q: torch.Tensor, q_expert: torch.Tensor, agent_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """eq. (8): L_q = sum over drones of ||q_i - q_i^expert||^2 / 30, averaged over the B graphs.

    q is the network's q* (first epochs) or the QP layer's output (later epochs); both (B, N, 30).
    """
    per_drone = (q - q_expert).square().sum(-1) / q.shape[-1]
    return (per_drone * _agents(q, agent_mask)).sum(-1).mean()


def collision_loss(
    g: torch.Tensor,
    q_samples: torch.Tensor,
    safe: torch.Tensor,
    sample_mask: torch.Tensor | None = None,
    agent_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """eq. (7), read as a sum (DESIGN.md reading notes): for each drone, softplus(g^T q^) over its safe
    random trajectories plus softplus(-g^T q^) over its unsafe ones, so that g^T q < 0 exactly on the
    safe set (Definition 1). Summed over drones and samples, averaged over the B graphs.

    g (B, N, 30); q_samples (B, N, S, 30) random ego-frame trajectories; safe (B, N, S) bool labels;
    sample_mask (B, N, S) marks real samples when drones have different numbers of them.
    """
    score = (g.unsqueeze(-2) * q_samples).sum(-1)  # g^T q^, (B, N, S)
    per_sample = F.softplus(torch.where(safe, score, -score))
    if sample_mask is not None:
        per_sample = per_sample * sample_mask
    per_drone = per_sample.sum(-1)
    return (per_drone * _agents(g, agent_mask)).sum(-1).mean()
