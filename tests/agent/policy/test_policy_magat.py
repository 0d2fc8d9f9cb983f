"""The MAGAT layer of eqs. (4)-(6) against a hand computation in numpy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.magat import MAGATLayer, attention_weights


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().double().numpy()


def _mlp(x: np.ndarray, l1: torch.nn.Linear, l2: torch.nn.Linear) -> np.ndarray:
    h = np.maximum(x @ _np(l1.weight).T + _np(l1.bias), 0)
    return h @ _np(l2.weight).T + _np(l2.bias)


def test_attention_rows_are_softmax_over_neighbours() -> None:
    torch.manual_seed(0)
    own, keys, w = torch.randn(4, 5), torch.randn(4, 5), torch.randn(5, 5)
    mask = torch.tensor([[0, 1, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 0]], dtype=torch.bool)
    e = attention_weights(own, keys.unsqueeze(0), w, 0.2, mask)
    torch.testing.assert_close(e.sum(-1), torch.tensor([1.0, 1.0, 0.0, 1.0]))
    assert (e[~mask] == 0).all()
    scores = own @ w @ keys.T
    scores = torch.where(scores > 0, scores, 0.2 * scores)
    torch.testing.assert_close(e[0, 1:3], torch.softmax(scores[0, 1:3], -1))


@pytest.mark.parametrize("self_through_codec", [False, True])
def test_layer_matches_equation_6(self_through_codec: bool) -> None:
    torch.manual_seed(1)
    f, f_out, g = 6, 4, 3
    layer = MAGATLayer(f, f_out, g, codec_hidden=7, self_through_codec=self_through_codec)
    x = torch.randn(5, f)
    adj = torch.rand(5, 5) > 0.4
    adj.fill_diagonal_(False)
    adj[4] = False  # drone 4 hears nobody
    own = layer.encode(x)
    out = layer.combine(x, own, layer.aggregate(own, own.unsqueeze(0), adj))

    xn, an = _np(x), _np(adj).astype(bool)
    e = _mlp(xn, layer.enc1, layer.enc2)
    w = _np(layer.attention)
    s = e @ w @ e.T
    s = np.where(s > 0, s, 0.2 * s)
    s = np.where(an, np.exp(s - s.max()), 0.0)
    att = s / np.maximum(s.sum(1, keepdims=True), 1e-300)
    agg = att @ e
    h = _np(layer.graph_filter.weight).T
    h0, h1 = h[:f], h[f:]
    self_term = _mlp(e, layer.dec1, layer.dec2) if self_through_codec else xn
    want = np.maximum(
        self_term @ h0 + _mlp(agg, layer.dec1, layer.dec2) @ h1 + _np(layer.graph_filter.bias), 0
    )
    np.testing.assert_allclose(_np(out), want, rtol=1e-5, atol=1e-6)
    assert own.shape == (5, g)  # the message: G numbers per drone


def test_last_layer_without_relu_can_go_negative() -> None:
    torch.manual_seed(2)
    layer = MAGATLayer(8, 30, 5, final_relu=False)
    x = torch.rand(8)
    out = layer.combine(x, layer.encode(x), torch.zeros(5))
    assert (out < 0).any()


def test_no_neighbours_aggregates_zero() -> None:
    layer = MAGATLayer(8, 4, 5)
    own = torch.randn(5)
    assert (layer.aggregate(own, torch.zeros(0, 5)) == 0).all()
    mask = torch.zeros(1, 3, dtype=torch.bool)
    assert (layer.aggregate(own.unsqueeze(0), torch.randn(1, 3, 5), mask) == 0).all()
