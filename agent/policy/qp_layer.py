"""The QP of eq. (1) as the network's last layer, differentiable for training (the paper's epochs
after epochs_i): q = argmin ||q - q*||^2 s.t. initial conditions, MINVO velocity/acceleration limits
and the learned row g^T q <= 0, built from agent/projection.py's `qp_constraints` (the same matrices
the run-time Projector solves).

Which layer and why: the paper uses OptNet (Amos & Kolter, 2017). Its reference implementation,
qpth, pins numpy<2 and pulls in cvxpy, so it cannot live in this environment. ProxQP's own torch
layer, `proxsuite.torch.qplayer.QPFunction`, solves the same problem family (H, g, A, b, C, l, u)
with the solver we already deploy, and differentiates the KKT conditions at the solution as OptNet
does; it is used here in its "structurally feasible" form. Its backward buffers are float32 whatever
the input dtype, so gradients carry ~1e-6 relative error (finite-difference tests use that tolerance).

Infeasible problems (the learned row contradicts the limits, or the limits the initial state): as in
the paper's training algorithm, the sample's output is q* itself (the initial guess), flagged in
`feasible`; the gradient then reaches q* directly.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from agent.projection import Limits, qp_constraints
from comms.trajectory import BSpline

Q_SIZE = 30
_INF = 1e20  # ProxQP's "no bound", as in agent/projection.py


class QPLayerOutput(NamedTuple):
    q: torch.Tensor  # (B, 30) float64 on the input device: the QP solution, or q* where infeasible
    feasible: torch.Tensor  # (B,) bool


class QPLayer(nn.Module):
    """eq. (1) on a batch: forward(q_star (B, 30), v0 (B, 3), a0 (B, 3), g (B, 30) or None).

    Computes in float64 (ProxQP's precision); inputs of other dtypes are converted and gradients flow
    back through the conversion. `use_constraint=False` leaves the g row out ("ours w/o opt").
    The g row is scaled to unit norm inside the QP: the same half-space, better conditioned.
    """

    def __init__(
        self,
        spline: BSpline,
        limits: Limits,
        use_constraint: bool = True,
        eps: float = 1e-9,
        max_iter: int = 1000,
        feasibility_slack: float = 1e-4,
    ) -> None:
        super().__init__()
        from proxsuite.torch.qplayer import QPFunction  # torch + proxsuite only when training

        self.use_constraint = use_constraint
        self.feasibility_slack = feasibility_slack
        self._qp = QPFunction(eps=eps, maxIter=max_iter)
        zero = np.zeros(3)
        base = qp_constraints(spline, limits, zero, zero)
        # b is linear in (v0, a0); recover its matrix from qp_constraints itself (so the row layout is
        # whatever projection.py uses) and check linearity once on a random state.
        columns = []
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1.0
            columns.append(qp_constraints(spline, limits, e[:3], e[3:]).b - base.b)
        b_map = np.stack(columns, axis=1)
        probe = np.random.default_rng(0).normal(size=6)
        if not np.allclose(qp_constraints(spline, limits, probe[:3], probe[3:]).b, base.b + b_map @ probe):
            raise RuntimeError("qp_constraints' b is not affine in (v0, a0); QPLayer cannot batch it")
        f64 = torch.float64
        self.register_buffer("A", torch.as_tensor(base.A, dtype=f64), persistent=False)
        self.register_buffer("b0", torch.as_tensor(base.b, dtype=f64), persistent=False)
        self.register_buffer("b_map", torch.as_tensor(b_map, dtype=f64), persistent=False)
        self.register_buffer("C", torch.as_tensor(base.C, dtype=f64), persistent=False)
        self.register_buffer("l", torch.as_tensor(base.l, dtype=f64), persistent=False)
        self.register_buffer("u", torch.as_tensor(base.u, dtype=f64), persistent=False)

    def equality_rhs(self, v0: torch.Tensor, a0: torch.Tensor) -> torch.Tensor:
        """b (B, 9) of A q = b for initial velocities / accelerations (B, 3)."""
        return self.b0 + torch.cat([v0, a0], dim=-1).to(torch.float64) @ self.b_map.T

    def forward(
        self, q_star: torch.Tensor, v0: torch.Tensor, a0: torch.Tensor, g: torch.Tensor | None = None
    ) -> QPLayerOutput:
        if q_star.dim() != 2 or q_star.shape[-1] != Q_SIZE:
            raise ValueError(f"q_star must be (B, 30), got {tuple(q_star.shape)}")
        bsz = q_star.shape[0]
        if v0.shape != (bsz, 3) or a0.shape != (bsz, 3):
            raise ValueError(f"v0, a0 must be ({bsz}, 3), got {tuple(v0.shape)}, {tuple(a0.shape)}")
        use_g = self.use_constraint and g is not None
        if self.use_constraint and g is None:
            raise ValueError(
                "this QPLayer has the learned row: pass g (B, 30), or build it with use_constraint=False"
            )
        # ProxQP solves on the CPU in float64; autograd carries gradients back across the copy.
        f64, cpu, device = torch.float64, torch.device("cpu"), q_star.device
        q_star64 = q_star.to(cpu, f64)
        eye = torch.eye(Q_SIZE, dtype=f64).expand(bsz, Q_SIZE, Q_SIZE)
        a_eq = self.A.to(cpu).expand(bsz, *self.A.shape)
        b = self.equality_rhs(v0.detach(), a0.detach()).to(cpu)
        c = self.C.to(cpu).expand(bsz, *self.C.shape)
        lower = self.l.to(cpu).expand(bsz, -1)
        upper = self.u.to(cpu).expand(bsz, -1)
        if use_g:
            g64 = g.to(cpu, f64)
            g_row = g64 / g64.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            c = torch.cat([c, g_row.unsqueeze(1)], dim=1)
            lower = torch.cat([lower, lower.new_full((bsz, 1), -_INF)], dim=1)
            upper = torch.cat([upper, upper.new_zeros(bsz, 1)], dim=1)
        q, _, _ = self._qp(eye, -q_star64, a_eq, b, c, lower, upper)
        feasible = self._feasible(q.detach(), a_eq, b, c.detach(), lower, upper)
        q = torch.where(feasible.unsqueeze(-1), q, q_star64)
        return QPLayerOutput(q.to(device), feasible.to(device))

    def _feasible(
        self,
        q: torch.Tensor,
        a_eq: torch.Tensor,
        b: torch.Tensor,
        c: torch.Tensor,
        lower: torch.Tensor,
        upper: torch.Tensor,
    ) -> torch.Tensor:
        # QPFunction reports no solver status; judge the returned point by its residuals instead.
        slack = self.feasibility_slack
        finite = torch.isfinite(q).all(-1)
        eq_ok = ((a_eq @ q.unsqueeze(-1)).squeeze(-1) - b).abs().amax(-1) <= slack
        cq = (c @ q.unsqueeze(-1)).squeeze(-1)
        in_ok = ((cq <= upper + slack) & (cq >= lower - slack)).all(-1)
        return finite & eq_ok & in_ok
