"""The differentiable QP layer: same solution as the run-time Projector, gradients that match finite
differences, and the paper's rule for infeasible problems (train on q*)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.qp_layer import QPLayer
from agent.projection import Limits, Projector
from comms.trajectory import BSpline

SPLINE = BSpline(1.0)
LIMITS = Limits(np.array([3.5, 3.5, 3.5]), np.array([20.0, 20.0, 9.6]))


def _case(rng: np.random.Generator, b: int) -> tuple[torch.Tensor, ...]:
    # Guesses far from dynamically feasible (large, noisy control points), so many limit rows bind.
    q_star = torch.tensor(rng.normal(size=(b, 30)) * 1.5)
    v0 = torch.tensor(rng.uniform(-2, 2, size=(b, 3)))
    a0 = torch.tensor(rng.uniform(-6, 6, size=(b, 3)))
    g = torch.tensor(rng.normal(size=(b, 30)))
    return q_star, v0, a0, g


@pytest.fixture(scope="module")
def layer() -> QPLayer:
    return QPLayer(SPLINE, LIMITS)


def test_forward_equals_the_runtime_projector(layer: QPLayer) -> None:
    rng = np.random.default_rng(0)
    q_star, v0, a0, g = _case(rng, 12)
    out = layer(q_star, v0, a0, g)
    projector = Projector(SPLINE, LIMITS)
    active = 0
    for i in range(12):
        ref = projector.project(q_star[i].numpy(), v0[i].numpy(), a0[i].numpy(), g[i].numpy())
        if ref.status.value != "ok":
            assert not out.feasible[i]
            continue
        assert out.feasible[i]
        np.testing.assert_allclose(out.q[i].numpy(), ref.q, atol=1e-4)
        active += abs(float(g[i] @ out.q[i])) < 1e-6
    assert active >= 3  # the learned row binds in several cases, so it is really tested


def test_without_the_learned_row(layer: QPLayer) -> None:
    rng = np.random.default_rng(1)
    q_star, v0, a0, g = _case(rng, 4)
    free = QPLayer(SPLINE, LIMITS, use_constraint=False)
    out = free(q_star, v0, a0)
    projector = Projector(SPLINE, LIMITS)
    for i in range(4):
        ref = projector.project(q_star[i].numpy(), v0[i].numpy(), a0[i].numpy())
        np.testing.assert_allclose(out.q[i].numpy(), ref.q, atol=1e-4)
    with pytest.raises(ValueError, match="pass g"):
        layer(q_star, v0, a0)


def test_gradients_match_finite_differences(layer: QPLayer) -> None:
    rng = np.random.default_rng(2)
    q_star, v0, a0, g = _case(rng, 3)
    weights = torch.tensor(rng.normal(size=(3, 30)))
    # Pick samples where the learned row binds: its gradient is then non-trivial.
    with torch.no_grad():
        base = layer(q_star, v0, a0, g)
    assert base.feasible.all()

    def loss(qs: torch.Tensor, gs: torch.Tensor) -> torch.Tensor:
        return (layer(qs, v0, a0, gs).q * weights).sum()

    qs = q_star.clone().requires_grad_(True)
    gs = g.clone().requires_grad_(True)
    loss(qs, gs).backward()
    h = 1e-5
    for tensor, grad in ((q_star, qs.grad), (g, gs.grad)):
        numeric = torch.zeros_like(tensor)
        for idx in [(0, 3), (0, 17), (1, 5), (1, 29), (2, 12), (2, 21)]:
            plus, minus = tensor.clone(), tensor.clone()
            plus[idx] += h
            minus[idx] -= h
            with torch.no_grad():
                args_p = (plus, g) if tensor is q_star else (q_star, plus)
                args_m = (minus, g) if tensor is q_star else (q_star, minus)
                numeric[idx] = (loss(*args_p) - loss(*args_m)) / (2 * h)
            # float32 backward buffers in proxsuite: ~1e-6 relative error on top of the FD error.
            assert grad[idx].item() == pytest.approx(numeric[idx].item(), rel=2e-3, abs=2e-4), idx
    assert gs.grad.abs().max() > 1e-3  # the row was active somewhere


def test_infeasible_problem_returns_the_guess(layer: QPLayer) -> None:
    rng = np.random.default_rng(3)
    q_star, v0, a0, g = _case(rng, 2)
    v0[1] = torch.tensor([9.0, 0.0, 0.0])  # beyond v_max: no trajectory can start like this
    q_star.requires_grad_(True)
    out = layer(q_star, v0, a0, g)
    assert out.feasible.tolist() == [True, False]
    torch.testing.assert_close(out.q[1], q_star[1].detach())
    out.q[1].sum().backward()
    torch.testing.assert_close(q_star.grad[1], torch.ones(30, dtype=torch.float64))


def test_float32_network_outputs_get_float64_gradients(layer: QPLayer) -> None:
    rng = np.random.default_rng(4)
    q_star, v0, a0, g = (t.float() for t in _case(rng, 2))
    q_star.requires_grad_(True)
    g.requires_grad_(True)
    out = layer(q_star, v0, a0, g)
    assert out.q.dtype == torch.float64
    out.q.pow(2).sum().backward()
    assert q_star.grad.dtype == torch.float32 and torch.isfinite(q_star.grad).all()
    assert torch.isfinite(g.grad).all()
