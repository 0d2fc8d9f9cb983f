"""PointBackProp (Algorithm 1) against hand computations, and its PNG rendering."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agent.policy.config import default_config
from agent.policy.model import PolicyNet
from agent.policy.pointnet import PointNet
from agent.policy.saliency import point_saliency, pointbackprop, render_saliency_png


def _set(layer: torch.nn.Linear, weight: np.ndarray, bias: np.ndarray) -> None:
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))


def test_identity_pointnet_by_hand() -> None:
    # T = I (the T-Net's output layer starts at zero), identity convolutions, zero bias: every h_i is
    # relu(p), with channel means [1/3, 4/3, 1] for the points below. Algorithm 1:
    #   s = [1/3, 4/3, 1]; s = h2 * s = [1/9, 16/9, 1] -> [0, 1, 8/15];
    #   s = h1 * s = [0, 4/3, 8/15] -> [0, 1, 0.4]
    net = PointNet(widths=(3, 3, 3), tnet_widths=(4,), tnet_fc_widths=(2,))
    for conv in net.convs:
        _set(conv, np.eye(3), np.zeros(3))
    points = torch.tensor([[1.0, 0, 0], [2.0, 2.0, 0], [0, 0, 3.0]])
    torch.testing.assert_close(point_saliency(net, points), torch.tensor([0.0, 1.0, 0.4]))


def test_hand_set_pointnet_matches_numpy_algorithm_1() -> None:
    rng = np.random.default_rng(0)
    widths, tnet_widths, fc = (4, 3, 2), (5,), (3,)
    net = PointNet(widths, tnet_widths, fc)
    params = {}
    for name, layer in [
        ("t1", net.tnet.convs[0]),
        ("tf", net.tnet.fcs[0]),
        ("to", net.tnet.out),
        ("c1", net.convs[0]),
        ("c2", net.convs[1]),
        ("c3", net.convs[2]),
    ]:
        w = rng.uniform(-1, 1, size=tuple(layer.weight.shape)).round(2)
        b = rng.uniform(0.1, 0.5, size=tuple(layer.bias.shape)).round(2)  # positive: keep ReLUs alive
        _set(layer, w, b)
        params[name] = (w, b)
    points = rng.uniform(-1, 1, size=(7, 3))
    mask = np.array([True] * 6 + [False])  # the last slot is padding

    def lin(x: np.ndarray, name: str) -> np.ndarray:
        w, b = params[name]
        return x @ w.T + b

    relu = lambda x: np.maximum(x, 0)  # noqa: E731
    present = points[mask]
    t = relu(lin(relu(lin(present, "t1")).max(0), "tf"))
    transform = (lin(t, "to") + np.eye(3).reshape(9)).reshape(3, 3)
    h1 = relu(lin(points @ transform, "c1"))
    h2 = relu(lin(h1, "c2"))
    h3 = relu(lin(h2, "c3"))
    means = [h.mean(1) for h in (h1, h2, h3)]
    s = means[2]
    for h in (means[1], means[0]):
        s = h * s
        lo, hi = s[mask].min(), s[mask].max()
        s = (s - lo) / (hi - lo)
    s[~mask] = 0.0

    got = point_saliency(net, torch.tensor(points, dtype=torch.float32), torch.tensor(mask))
    np.testing.assert_allclose(got.numpy(), s, rtol=1e-4, atol=1e-5)
    assert got[mask].min() == 0.0 and got[mask].max() == pytest.approx(1.0)


def test_saliency_is_equivariant_to_point_order() -> None:
    torch.manual_seed(0)
    net = PolicyNet(default_config())
    torch.nn.init.normal_(net.point_encoder.tnet.out.weight, std=0.05)
    pts = torch.rand(200, 3) * 2 - 1
    perm = torch.randperm(200)
    a, b = point_saliency(net, pts), point_saliency(net, pts[perm])
    torch.testing.assert_close(a[perm], b, rtol=1e-4, atol=1e-5)
    assert ((a >= 0) & (a <= 1)).all()


def test_batched_masked_and_degenerate_maps() -> None:
    h = [torch.rand(2, 5, 4), torch.rand(2, 5, 3)]
    mask = torch.tensor([[True, True, True, False, False], [False] * 5])
    s = pointbackprop(h, mask)
    assert s.shape == (2, 5)
    assert (s[~mask] == 0).all()
    assert s[0, :3].max() == 1.0 and s[0, :3].min() == 0.0
    flat = pointbackprop([torch.ones(4, 2), torch.ones(4, 2)])
    assert (flat == 1).all()  # no point stands out: all fully drawn, not 0/0
    with pytest.raises(ValueError):
        pointbackprop([])


def test_saliency_refuses_pointnet2() -> None:
    net = PolicyNet(default_config().replace(point_encoder="pointnet2_maxpool"))
    with pytest.raises(ValueError, match="PointNet2"):
        point_saliency(net, torch.rand(10, 3))


def test_render_writes_a_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = {0: rng.normal(size=(50, 3)), 3: rng.normal(size=(40, 3)) + 2}
    sal = {0: rng.uniform(size=50), 3: rng.uniform(size=40)}
    out = render_saliency_png(pts, sal, tmp_path / "sub" / "saliency.png", title="two drones")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    with pytest.raises(ValueError, match="different drones"):
        render_saliency_png(pts, {0: sal[0]}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="saliency values"):
        render_saliency_png({0: pts[0]}, {0: sal[0][:10]}, tmp_path / "bad.png")
