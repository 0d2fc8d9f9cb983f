"""The GNN layer of eqs. (4)-(6): a MAGAT graph filter (Li et al., 2021) with K = 1 whose
communicated signal is compressed by a point-wise encoder e: F -> G and decoded by d: G -> F.

model.py stacks five of them (three in the trajectory branch, two in the collision branch); each
drone sends, per layer and tick, the G numbers e(x_i) of that layer's input (agent/node.py puts them
on `swarm/<id>/layer<k>`).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _linear(layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    # F.linear on the layer's tensors skips nn.Module.__call__ (hooks bookkeeping), which costs as much
    # as the product itself at these sizes (one vector per drone).
    return F.linear(x, layer.weight, layer.bias)


def attention_weights(
    query: torch.Tensor,
    keys: torch.Tensor,
    weight: torch.Tensor,
    slope: float,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """E_ij = softmax over neighbours j of LeakyReLU(query_i^T W key_j), eq. (5).

    query (..., G), keys (..., n, G) (broadcastable), W (G, G), mask (..., n) bool (True = j is a
    neighbour) or None (every key is one). Returns (..., n), zero where mask is False; a row with no
    neighbour is all zeros (nothing to aggregate) instead of softmax's 0/0.
    """
    scores = (keys @ (query @ weight).unsqueeze(-1)).squeeze(-1)
    scores = F.leaky_relu(scores, slope)
    if mask is None:
        return torch.softmax(scores, dim=-1)
    scores = scores.masked_fill(~mask, float("-inf"))
    # Subtract the row max for stability; a row of -inf only (no neighbour) keeps a finite shift.
    shift = scores.amax(dim=-1, keepdim=True).detach().clamp_min(-1e30)
    w = torch.exp(scores - shift)
    return w / w.sum(dim=-1, keepdim=True).clamp_min(1e-30)


class MAGATLayer(nn.Module):
    """x' = act( x H_0 + d( sum_j (E o A)_ij e(x_j) ) H_1 ), eq. (6) with K = 1, act = ReLU (eq. 7).

    Readings of eq. (6) made here:
    - Attention is computed on the encoded features, E_ij from e(x_i) and e(x_j), not on x: e(x_j)
      is the only thing a neighbour sends, so it is all a receiver can score.
    - The k = 0 term is x H_0: it involves no communication, so compressing the drone's own
      features through G = 5 numbers would only lose information. `self_through_codec=True` gives
      the literal d(e(x)) H_0 instead.
    - `final_relu=False` drops the ReLU; used on the last trajectory layer so q* (metres, ego frame)
      can be negative.
    - A (the communication graph) has no self loops: N_i excludes i, as in the paper's definition.
      A drone with no neighbour aggregates the zero vector, so its k = 1 term is d(0) H_1.

    H_0 and H_1 are stored stacked in one Linear over [x, d(.)] (weight[:, :F] = H_0^T, weight[:, F:]
    = H_1^T, one bias): the same sum, one matrix-vector product instead of two.
    e_theta and d_theta are two-layer ReLU MLPs (F -> codec_hidden -> G and back), linear outputs.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        message_dim: int = 5,
        codec_hidden: int = 64,
        final_relu: bool = True,
        self_through_codec: bool = False,
        attention_slope: float = 0.2,
    ) -> None:
        super().__init__()
        self.in_dim, self.out_dim, self.message_dim = in_dim, out_dim, message_dim
        self.final_relu = final_relu
        self.self_through_codec = self_through_codec
        self.attention_slope = attention_slope
        self.enc1, self.enc2 = nn.Linear(in_dim, codec_hidden), nn.Linear(codec_hidden, message_dim)
        self.dec1, self.dec2 = nn.Linear(message_dim, codec_hidden), nn.Linear(codec_hidden, in_dim)
        self.attention = nn.Parameter(torch.empty(message_dim, message_dim))
        nn.init.xavier_uniform_(self.attention)
        self.graph_filter = nn.Linear(2 * in_dim, out_dim)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """e_theta(x): (..., F) -> (..., G), the message this drone sends for this layer."""
        return _linear(self.enc2, torch.relu(_linear(self.enc1, x)))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """d_theta(z): (..., G) -> (..., F)."""
        return _linear(self.dec2, torch.relu(_linear(self.dec1, z)))

    def aggregate(
        self, own: torch.Tensor, messages: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """sum_j E_ij m_j for own encoding (..., G), neighbours' messages (..., n, G), mask (..., n)
        (None: all n are neighbours). n = 0 gives the zero vector."""
        if messages.shape[-2] == 0:
            return torch.zeros_like(own)
        weights = attention_weights(own, messages, self.attention, self.attention_slope, mask)
        return (weights.unsqueeze(-2) @ messages).squeeze(-2)

    def combine(self, x: torch.Tensor, own: torch.Tensor, aggregated: torch.Tensor) -> torch.Tensor:
        """The filter output from the layer input x (..., F), its encoding and the aggregate (..., G)."""
        self_term = self.decode(own) if self.self_through_codec else x
        out = _linear(self.graph_filter, torch.cat([self_term, self.decode(aggregated)], dim=-1))
        return torch.relu(out) if self.final_relu else out

    def forward(
        self, x: torch.Tensor, messages: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x (..., F); messages (..., n, G) received for this layer; mask (..., n) or None.
        Returns (x', own message e(x) (..., G))."""
        own = self.encode(x)
        return self.combine(x, own, self.aggregate(own, messages, mask)), own


class MLPLayer(nn.Module):
    """The "ours w/o GNN" ablation: the same widths, a plain Linear + ReLU, nothing sent."""

    def __init__(self, in_dim: int, out_dim: int, final_relu: bool = True) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)
        self.final_relu = final_relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.linear(x)
        return torch.relu(out) if self.final_relu else out
