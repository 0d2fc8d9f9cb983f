"""PolicyNet.agent_layers (one drone's GNN layers and heads, model.py) in numpy, for inference.

Why: at one drone's sizes (one feature vector, a few neighbours) the GNN is about 60 small products
and elementwise steps, and torch's per-operation dispatch cost as much as the arithmetic: on the
shipped model, 0.55 ms for torch's agent_layers against 0.32 ms here, isolated on one core (the
real-time plan pays it on every scan). The weights are views of the model's tensors (no
copy, so memory-mapped weights stay shared between agents); the same float32 arithmetic as the torch
form up to summation order (within 1e-5 of it, tests/agent/policy/test_policy_numpy_layers.py).
Training, the batched form and PointNet stay in torch.
"""

from __future__ import annotations

import numpy as np
import torch

from agent.policy.magat import MAGATLayer, MLPLayer
from agent.policy.model import PolicyNet


def _weights(layer: torch.nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return layer.weight.detach().numpy(), layer.bias.detach().numpy()


def _affine(params: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    return params[0] @ x + params[1]


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=x)


class _Layer:
    """One MAGATLayer (eq. (6), K = 1) or MLPLayer, as magat.py computes it for one drone."""

    def __init__(self, layer: MAGATLayer | MLPLayer) -> None:
        self.gnn = isinstance(layer, MAGATLayer)
        self.final_relu = layer.final_relu
        if self.gnn:
            self.enc1, self.enc2 = _weights(layer.enc1), _weights(layer.enc2)
            self.dec1, self.dec2 = _weights(layer.dec1), _weights(layer.dec2)
            self.attention = layer.attention.detach().numpy()
            self.slope = np.float32(layer.attention_slope)
            self.graph_filter = _weights(layer.graph_filter)
            self.self_through_codec = layer.self_through_codec
        else:
            self.linear = _weights(layer.linear)

    def decode(self, z: np.ndarray) -> np.ndarray:
        return _affine(self.dec2, _relu(_affine(self.dec1, z)))

    def __call__(self, x: np.ndarray, heard: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """x (F,), heard (n, G) this layer's neighbour messages (None for an MLP layer) -> (x', the
        message this drone sends for the layer, or None for an MLP layer)."""
        if not self.gnn:
            out = _affine(self.linear, x)
            return (_relu(out) if self.final_relu else out), None
        own = _affine(self.enc2, _relu(_affine(self.enc1, x)))
        if heard is not None and len(heard):
            # attention_weights with every key a neighbour: softmax_j LeakyReLU(own^T W m_j).
            scores = heard @ (own @ self.attention)
            scores = np.where(scores > 0, scores, scores * self.slope)
            weights = np.exp(scores - scores.max())
            aggregated = (weights / weights.sum()) @ heard
        else:
            aggregated = np.zeros_like(own)
        self_term = self.decode(own) if self.self_through_codec else x
        out = _affine(self.graph_filter, np.concatenate([self_term, self.decode(aggregated)]))
        return (_relu(out) if self.final_relu else out), own


class NumpyAgentLayers:
    """`model.agent_layers` + `output_q` for one drone: (traj input (S,), pooled (256,), state (13,),
    heard (n, L, G)) -> (q* (30,), g (30,) or None, outgoing (L, G)), all float32 numpy arrays."""

    def __init__(self, model: PolicyNet) -> None:
        self.model = model
        self.branches = [[_Layer(layer) for layer in model.traj_layers]]
        if model.collision_head is not None:
            self.branches.append([_Layer(layer) for layer in model.collision_layers])
        self.head = None if model.collision_head is None else _weights(model.collision_head)
        self.state_seen = model.state_seen.numpy()
        self.message_dim = model.config.G

    def __call__(
        self, traj: np.ndarray, pooled: np.ndarray, state: np.ndarray, heard: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        seen = state if self.model.config.use_acceleration else state * self.state_seen
        inputs = [np.concatenate([traj, seen])] + ([pooled] if self.head is not None else [])
        outputs, outgoing = [], []
        k = 0
        for x, layers in zip(inputs, self.branches, strict=True):
            for layer in layers:
                x, own = layer(x, heard[:, k] if layer.gnn else None)
                if own is not None:
                    outgoing.append(own)
                    k += 1
            outputs.append(x)
        g = None if self.head is None else _affine(self.head, outputs[1])
        with torch.inference_mode():  # output_q: a few elementwise steps, kept in one place (model.py)
            q_star = self.model.output_q(torch.from_numpy(outputs[0]), torch.from_numpy(state)).numpy()
        sent = np.stack(outgoing) if outgoing else np.zeros((0, self.message_dim), np.float32)
        return q_star, g, sent
