"""The paper's losses, eqs. (7) and (8), against direct formulas."""

from __future__ import annotations

import math

import pytest
import torch

from agent.policy.losses import collision_loss, trajectory_loss


def test_trajectory_loss_is_eq_8() -> None:
    torch.manual_seed(0)
    q, q_exp = torch.randn(2, 3, 30), torch.randn(2, 3, 30)
    per_graph = [sum(float(((q[b, i] - q_exp[b, i]) ** 2).sum()) / 30 for i in range(3)) for b in range(2)]
    assert trajectory_loss(q, q_exp).item() == pytest.approx(sum(per_graph) / 2, rel=1e-6)
    mask = torch.tensor([[True, True, False], [True, False, False]])
    masked = [
        sum(float(((q[b, i] - q_exp[b, i]) ** 2).sum()) / 30 for i in range(3) if mask[b, i])
        for b in range(2)
    ]
    assert trajectory_loss(q, q_exp, mask).item() == pytest.approx(sum(masked) / 2, rel=1e-6)
    assert trajectory_loss(q_exp, q_exp).item() == 0.0


def test_collision_loss_is_eq_7_read_as_a_sum() -> None:
    g = torch.zeros(1, 1, 30)
    g[0, 0, 0] = 1.0  # g^T q = q[0]
    q = torch.zeros(1, 1, 3, 30)
    q[0, 0, :, 0] = torch.tensor([-2.0, 3.0, 0.5])
    safe = torch.tensor([[[True, False, True]]])
    softplus = lambda x: math.log1p(math.exp(x))  # noqa: E731
    want = softplus(-2.0) + softplus(-3.0) + softplus(0.5)  # safe: [g q]^+, unsafe: [-g q]^+
    assert collision_loss(g, q, safe).item() == pytest.approx(want, rel=1e-6)
    keep = torch.tensor([[[True, True, False]]])
    assert collision_loss(g, q, safe, keep).item() == pytest.approx(softplus(-2.0) + softplus(-3.0), rel=1e-6)


def test_collision_loss_rewards_the_right_sign() -> None:
    torch.manual_seed(1)
    q = torch.randn(2, 4, 16, 30)
    direction = torch.randn(30)
    safe = (q @ direction) < 0  # a separable labelling
    right = collision_loss(direction.expand(2, 4, 30) * 10, q, safe)
    wrong = collision_loss(-direction.expand(2, 4, 30) * 10, q, safe)
    assert right < 0.1 * wrong
