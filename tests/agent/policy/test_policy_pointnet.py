"""PointNet and PointNet++: shapes, permutation invariance, and padded points being inert."""

from __future__ import annotations

import torch

from agent.policy.pointnet import PointNet, masked_max
from agent.policy.pointnet2 import PointNet2, farthest_point_sampling


def _perturb_tnet(net: PointNet) -> None:
    # The T-Net's output layer starts at zero (T = I); give it weights so the tests exercise T.
    torch.nn.init.normal_(net.tnet.out.weight, std=0.1)


def test_shapes_and_intermediates() -> None:
    torch.manual_seed(0)
    net = PointNet()
    out = net(torch.randn(2, 5, 40, 3), torch.ones(2, 5, 40, dtype=torch.bool))
    assert out.features.shape == (2, 5, 40, 256)
    assert [h.shape[-1] for h in out.intermediates] == [64, 128, 256]
    assert out.intermediates[-1] is out.features
    assert out.transform.shape == (2, 5, 3, 3)
    assert all((h >= 0).all() for h in out.intermediates)  # ReLU after each block


def test_tnet_starts_at_identity() -> None:
    net = PointNet()
    t = net.tnet(torch.randn(7, 3))
    torch.testing.assert_close(t, torch.eye(3))


def test_pooled_features_are_permutation_invariant() -> None:
    torch.manual_seed(1)
    net = PointNet()
    _perturb_tnet(net)
    pts = torch.randn(50, 3)
    perm = torch.randperm(50)
    a, b = net(pts), net(pts[perm])
    torch.testing.assert_close(masked_max(a.features, None), masked_max(b.features, None))
    torch.testing.assert_close(a.features[perm], b.features, rtol=1e-5, atol=1e-6)


def test_padded_points_are_inert() -> None:
    torch.manual_seed(2)
    net = PointNet()
    _perturb_tnet(net)
    real = torch.randn(20, 3)
    padded = torch.cat([real, 100 * torch.randn(12, 3)])  # garbage in the padded slots
    mask = torch.arange(32) < 20
    a, b = net(real), net(padded, mask)
    torch.testing.assert_close(a.transform, b.transform)
    torch.testing.assert_close(a.features, b.features[:20], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(
        masked_max(a.features, None), masked_max(b.features, mask), rtol=1e-5, atol=1e-5
    )


def test_masked_max_of_nothing_is_zero() -> None:
    x = torch.rand(2, 4, 8)
    assert (masked_max(x, torch.zeros(2, 4, dtype=torch.bool)) == 0).all()
    assert masked_max(torch.rand(0, 8), None).shape == (8,)


def test_farthest_point_sampling_spreads_and_flags_short_clouds() -> None:
    pts = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0], [0, 0, 0]]])
    mask = torch.tensor([[True, True, True, True, False]])
    idx, valid = farthest_point_sampling(pts, mask, 3)
    assert idx[0, 0] == 0 and set(idx[0].tolist()) == {0, 2, 3}
    assert valid.all()
    idx, valid = farthest_point_sampling(pts, mask, 6)
    assert valid[0].tolist() == [True] * 4 + [False] * 2
    assert (idx[0, :4].sort().values == torch.tensor([0, 1, 2, 3])).all()


def test_pointnet2_padded_points_are_inert() -> None:
    torch.manual_seed(3)
    net = PointNet2(n_centroids=16, radius=0.3, n_samples=8)
    real = torch.rand(40, 3)
    padded = torch.cat([real, torch.rand(10, 3)])
    mask = torch.arange(50) < 40
    fa, ma = net(real)
    fb, mb = net(padded, mask)
    assert ma.all() and mb.all()
    torch.testing.assert_close(fa, fb)
    f_empty, m_empty = net(torch.zeros(10, 3), torch.zeros(10, dtype=torch.bool))
    assert not m_empty.any() and f_empty.shape == (16, 256)
