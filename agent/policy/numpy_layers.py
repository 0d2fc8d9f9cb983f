"""One drone's network at run time in numpy: PolicyNet.agent_layers (the GNN layers and heads, model.py)
and the PointNet summary (pointnet.py, dmon.py), for inference.

Why: at one drone's sizes (one feature vector, a few neighbours) the GNN is about 60 small products
and elementwise steps, and torch's per-operation dispatch cost as much as the arithmetic (the
real-time plan pays it on every scan). PointNet is a few GEMMs over the scan's points, where torch's
dispatch and its cold start after the scan guide cost more than the FLOPs. On a recorded flight of
the shipped model (docs/benchmarks.md), per plan: PointNet 0.48 ms against torch's 0.77, GNN layers
and heads 0.26 ms against 0.61 before the folds below.

Folds, computed once at construction (in float64, rounded to float32): the decoder's last layer into
the graph filter, d(z) H_1 = relu(z D_1 + c_1) (D_2 H_1) + c_2 H_1 (two affine maps with no
nonlinearity between are one; the model has no batch norm to fold), so the (F -> out) product on
the decoded aggregate becomes a (codec_hidden -> out) one; with no neighbour that whole term is a
constant; q_scale into the last trajectory layer (it has no ReLU; a power of two scales exactly); the
T-Net's identity into its output bias. The remaining weights are views of the model's tensors (no
copy, so memory-mapped weights stay shared between agents); the folded ones are small copies
(codec_hidden columns, about 0.4 MB per agent for the shipped model). The numbers are the torch
form's up to float32 rounding: within 1e-5 of it (tests/agent/policy/test_policy_numpy_layers.py).
Training and the batched form stay in torch; PointNet++ has no numpy form.

Products go through numpy's BLAS (OpenBLAS), which splits a product over every core unless told
otherwise: `limit_blas_threads` keeps it on the drone's one thread, as torch.set_num_threads does for
torch.
"""

from __future__ import annotations

import ctypes

import numpy as np
import torch

from agent.policy.dmon import _MIN_CLUSTER_SIZE
from agent.policy.magat import MAGATLayer, MLPLayer
from agent.policy.model import PolicyNet
from agent.policy.pointnet import PointNet

# The thread-count setters OpenBLAS builds export (numpy's wheels prefix theirs with scipy_).
_BLAS_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)
_SELU_ALPHA = 1.6732632423543772848170429916717
_SELU_SCALE = 1.0507009873554804934193349852946


def limit_blas_threads(threads: int) -> bool:
    """Set the thread count of the OpenBLAS libraries this process has loaded (numpy's among them) to
    `threads`. Process-wide. Returns False (and changes nothing) where none is found (another BLAS,
    or no /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line}
    except OSError:
        return False
    done = False
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter.argtypes = [ctypes.c_int]
                setter(int(threads))
                done = True
                break
    return done


def _weights(layer: torch.nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return layer.weight.detach().numpy(), layer.bias.detach().numpy()


def _affine(params: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    return params[0] @ x + params[1]


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=x)


def _f32(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)


class _Layer:
    """One MAGATLayer (eq. (6), K = 1) or MLPLayer, as magat.py computes it for one drone, with the
    decoder's last layer folded into the graph filter. `scale` multiplies the layer's output (the
    trajectory branch's q_scale on its last layer, which has no ReLU)."""

    def __init__(self, layer: MAGATLayer | MLPLayer, scale: float = 1.0) -> None:
        self.gnn = isinstance(layer, MAGATLayer)
        self.final_relu = layer.final_relu
        if scale != 1.0 and self.final_relu:
            raise ValueError("an output scale folds only into a layer without a ReLU")
        if not self.gnn:
            w, b = _weights(layer.linear)
            self.linear = (w, b) if scale == 1.0 else (_f32(w * scale), _f32(b * scale))
            return
        self.enc1, self.enc2 = _weights(layer.enc1), _weights(layer.enc2)
        self.dec1 = _weights(layer.dec1)
        self.attention = layer.attention.detach().numpy()
        self.slope = np.float32(layer.attention_slope)
        self.self_through_codec = layer.self_through_codec
        weight, bias = _weights(layer.graph_filter)
        f = layer.in_dim
        d2 = layer.dec2.weight.detach().double().numpy()  # (F, hidden)
        c2 = layer.dec2.bias.detach().double().numpy()  # (F,)
        h0, h1 = weight[:, :f].astype(np.float64), weight[:, f:].astype(np.float64)
        # x' = x H_0 + relu(a D_1 + c_1) (D_2 H_1) + (b + c_2 H_1), in column-vector form below.
        folded_bias = bias.astype(np.float64) + h1 @ c2
        if self.self_through_codec:  # the own term decoded too: d(e(x)) H_0 folds the same way
            self.self_weight = _f32(scale * (h0 @ d2))
            folded_bias += h0 @ c2
        elif scale != 1.0:
            self.self_weight = _f32(scale * h0)
        else:
            self.self_weight = weight[:, :f]  # a view of the model's graph filter (row stride 2F)
        self.aggregate_weight = _f32(scale * (h1 @ d2))  # (out, hidden)
        self.bias = _f32(scale * folded_bias)
        # No neighbour: the aggregate is 0, so its term is relu(c_1) (D_2 H_1) + bias, a constant.
        lone = np.maximum(self.dec1[1].astype(np.float64), 0.0)
        self.lone_term = _f32(scale * (h1 @ d2) @ lone + scale * folded_bias)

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
            out = self.aggregate_weight @ _relu(_affine(self.dec1, aggregated))
            out += self.bias
        else:
            out = self.lone_term.copy()
        own_input = _relu(_affine(self.dec1, own)) if self.self_through_codec else x
        out += self.self_weight @ own_input
        return (_relu(out) if self.final_relu else out), own


class NumpyAgentLayers:
    """`model.agent_layers` + `output_q` for one drone: (traj input (S,), pooled (256,), state (13,),
    heard (n, L, G)) -> (q* (30,), g (30,) or None, outgoing (L, G)), all float32 numpy arrays."""

    def __init__(self, model: PolicyNet) -> None:
        self.model = model
        c = model.config
        n_traj = len(model.traj_layers)
        traj = [
            _Layer(layer, c.q_scale if i == n_traj - 1 else 1.0) for i, layer in enumerate(model.traj_layers)
        ]
        self.branches = [traj]
        if model.collision_head is not None:
            self.branches.append([_Layer(layer) for layer in model.collision_layers])
        self.head = None if model.collision_head is None else _weights(model.collision_head)
        self.state_seen = model.state_seen.numpy()
        self.message_dim = c.G
        self.R, self.fade_m = np.float32(c.R), np.float32(c.q_goal_fade_m)
        self.ramp, self.greville = model.ramp.numpy(), model.greville.numpy()
        self.v_max = model.v_max.numpy()

    def output_q(self, scaled: np.ndarray, state: np.ndarray) -> np.ndarray:
        """model.output_q on the branch output already multiplied by q_scale (folded into its last
        layer): the fade near the goal and the base guess, the same float32 steps."""
        c = self.model.config
        if c.q_residual and c.q_base == "goal":
            goal = state[0:3] * self.R
            if c.q_goal_fade_m > 0:
                scaled = scaled * min(np.float32(np.sqrt(goal @ goal)) / self.fade_m, np.float32(1.0))
            return scaled + (goal[:, None] * self.ramp).reshape(-1)
        if c.q_residual:
            return scaled + ((state[3:6] * self.v_max)[:, None] * self.greville).reshape(-1)
        return scaled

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
        q_star = self.output_q(outputs[0], state)
        sent = np.stack(outgoing) if outgoing else np.zeros((0, self.message_dim), np.float32)
        return q_star, g, sent


def _selu(x: np.ndarray) -> np.ndarray:
    return _SELU_SCALE * np.where(x > 0, x, _SELU_ALPHA * np.expm1(np.minimum(x, 0.0))).astype(np.float32)


class NumpyPointNet:
    """`model.summarise_points(points, None)` for one drone's present points (m, 3) float32 ->
    (traj (S,), pooled (256,)) float32: PointNet (T-Net, kernel-1 convolutions) then the max-pool and,
    for the paper's encoder, DMoN's cluster values. The weights are views of the model's tensors but
    for DMoN's stacked assignment + readout (52 rows) and the T-Net's output bias (identity added)."""

    def __init__(self, model: PolicyNet) -> None:
        encoder = model.point_encoder
        if not isinstance(encoder, PointNet):
            raise ValueError(f"no numpy form of {type(encoder).__name__}")
        # Row-major (m, C) activations times W^T: W.T is a transposed view, no copy.
        self.tnet_convs = [(w.T, b) for w, b in map(_weights, encoder.tnet.convs)]
        self.tnet_fcs = [_weights(fc) for fc in encoder.tnet.fcs]
        out_w, out_b = _weights(encoder.tnet.out)
        self.tnet_out = (out_w, _f32(out_b.astype(np.float64) + np.eye(3).reshape(9)))
        first_w, self.first_b = _weights(encoder.convs[0])
        self.first_wt = first_w.T  # (3, 64)
        self.convs = [(w.T, b) for w, b in map(_weights, encoder.convs[1:])]
        self.out_dim = encoder.out_dim
        self.tnet_dim = encoder.tnet.convs[-1].out_features
        dmon = model.dmon
        if dmon is None:
            self.dmon = None
        else:
            self.n_clusters = dmon.n_clusters
            weight = np.concatenate(
                [dmon.assign.weight.detach().numpy(), dmon.readout.weight.detach().numpy()]
            )
            bias = np.concatenate([dmon.assign.bias.detach().numpy(), np.zeros(1, np.float32)])
            self.dmon = (_f32(weight.T), bias)
            self.readout_bias = dmon.readout.bias.detach().numpy()

    @staticmethod
    def _conv(x: np.ndarray, params: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        out = x @ params[0]
        out += params[1]
        return np.maximum(out, 0.0, out=out)

    def __call__(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = points.shape[0]
        x = points
        for params in self.tnet_convs:
            x = self._conv(x, params)
        t = x.max(axis=0) if m else np.zeros(self.tnet_dim, np.float32)
        for params in self.tnet_fcs:
            t = _relu(_affine(params, t))
        transform = _affine(self.tnet_out, t).reshape(3, 3)
        # (points @ T) W^T = points @ (T W^T), as PointNet.forward folds it.
        x = self._conv(points, (transform @ self.first_wt, self.first_b))
        for params in self.convs:
            x = self._conv(x, params)
        pooled = x.max(axis=0) if m else np.zeros(self.out_dim, np.float32)
        if self.dmon is None:
            return pooled, pooled
        out = x @ self.dmon[0]
        out += self.dmon[1]
        k = self.n_clusters
        logits, scalar = out[:, :k], out[:, k]
        logits -= logits.max(axis=1, keepdims=True) if m else 0.0
        assignments = np.exp(logits, out=logits)
        assignments /= assignments.sum(axis=1, keepdims=True)
        sizes = np.maximum(assignments.sum(axis=0), np.float32(_MIN_CLUSTER_SIZE))
        values = _selu(scalar @ assignments / sizes + self.readout_bias)
        return values, pooled
