"""DMoN pooling and losses against direct dense formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.dmon import (
    DMoNPooling,
    collapse_loss,
    dmon_losses,
    proximity_graph,
    spectral_loss,
)


def test_assignments_and_values() -> None:
    torch.manual_seed(0)
    pool = DMoNPooling(16, 5)
    x = torch.rand(3, 10, 16)
    mask = torch.arange(10).expand(3, 10) < torch.tensor([[10], [4], [0]])
    out = pool(x, mask)
    assert out.values.shape == (3, 5) and out.assignments.shape == (3, 10, 5)
    sums = out.assignments.sum(-1)
    torch.testing.assert_close(sums, mask.float())
    # The values equal a readout of DMoN's pooled (cluster-mean) features, formed explicitly here.
    pooled = pool.pooled_features(x, out.assignments)  # (3, 5, 16)
    explicit = torch.nn.functional.selu(pool.readout(pooled).squeeze(-1))
    torch.testing.assert_close(out.values[:2], explicit[:2], rtol=1e-5, atol=1e-6)
    # An empty cloud has no cluster mass: every value is SELU(bias).
    torch.testing.assert_close(out.values[2], torch.nn.functional.selu(pool.readout.bias).expand(5))


def test_padded_points_do_not_change_values() -> None:
    torch.manual_seed(1)
    pool = DMoNPooling(8, 4)
    x = torch.rand(6, 8)
    padded = torch.cat([x, 50 * torch.rand(3, 8)])
    mask = torch.arange(9) < 6
    torch.testing.assert_close(pool(x).values, pool(padded, mask).values)


def test_proximity_graph_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, size=(2, 30, 3))
    mask = np.ones((2, 30), dtype=bool)
    mask[1, 20:] = False
    edges = proximity_graph(torch.tensor(pts), torch.tensor(mask), 0.3).numpy()
    got = set(map(tuple, edges.T.tolist()))
    want = set()
    for g in range(2):
        for i in range(30):
            for j in range(30):
                if i != j and mask[g, i] and mask[g, j] and np.linalg.norm(pts[g, i] - pts[g, j]) <= 0.3:
                    want.add((g * 30 + i, g * 30 + j))
    assert got == want and len(want) > 0


def _dense_modularity_loss(c: np.ndarray, a: np.ndarray) -> float:
    d = a.sum(1)
    two_m = d.sum()
    b = a - np.outer(d, d) / two_m
    return -np.trace(c.T @ b @ c) / two_m


def test_spectral_loss_matches_the_dense_formula() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 1, size=(3, 25, 3))
    mask = np.ones((3, 25), dtype=bool)
    mask[2, 15:] = False
    c = rng.dirichlet(np.ones(4), size=(3, 25)) * mask[..., None]
    edges = proximity_graph(torch.tensor(pts), torch.tensor(mask), 0.35)
    got = spectral_loss(torch.tensor(c), edges).numpy()
    for g in range(3):
        diff = pts[g][:, None] - pts[g][None]
        a = (
            (np.linalg.norm(diff, axis=-1) <= 0.35)
            & ~np.eye(25, dtype=bool)
            & mask[g][:, None]
            & mask[g][None]
        )
        assert got[g] == pytest.approx(_dense_modularity_loss(c[g], a.astype(float)), rel=1e-9)


def test_spectral_loss_prefers_the_true_clusters() -> None:
    rng = np.random.default_rng(2)
    blob = np.concatenate([rng.normal(0, 0.05, (20, 3)), rng.normal(1, 0.05, (20, 3))])[None]
    mask = torch.ones(1, 40, dtype=torch.bool)
    edges = proximity_graph(torch.tensor(blob), mask, 0.3)
    truth = torch.zeros(1, 40, 2, dtype=torch.float64)
    truth[0, :20, 0] = truth[0, 20:, 1] = 1
    mixed = torch.full((1, 40, 2), 0.5, dtype=torch.float64)
    assert spectral_loss(truth, edges) < spectral_loss(mixed, edges) - 0.4  # modularity 0.5 vs 0
    assert spectral_loss(truth, torch.zeros(2, 0, dtype=torch.long)).item() == 0.0  # no edges


def test_collapse_loss_range() -> None:
    k, n = 4, 8
    balanced = torch.eye(k).repeat(n // k, 1).unsqueeze(0)
    collapsed = torch.zeros(1, n, k)
    collapsed[..., 0] = 1
    mask = torch.ones(1, n, dtype=torch.bool)
    assert collapse_loss(balanced, mask).item() == pytest.approx(0.0, abs=1e-6)
    assert collapse_loss(collapsed, mask).item() == pytest.approx(k**0.5 - 1)
    assert collapse_loss(collapsed, torch.zeros(1, n, dtype=torch.bool)).item() == 0.0


def test_losses_train_the_assignment() -> None:
    torch.manual_seed(3)
    pool = DMoNPooling(3, 6)
    pts = torch.rand(2, 50, 3)
    mask = torch.ones(2, 50, dtype=torch.bool)
    losses = dmon_losses(pool(pts, mask).assignments, pts, mask, radius=0.3)
    losses.total().backward()
    assert torch.isfinite(pool.assign.weight.grad).all() and pool.assign.weight.grad.abs().sum() > 0
