"""Behavioural cloning of the expert (paper, Sec. TRAINING and Algorithm 2), on the batched form.

Each tick of a mission is one graph: its flying drones' observations (features.py), the expert's q
(eq. 8's label) and the random trajectories with their Definition 1 labels (eq. 7's). Loss per
batch of graphs: L_q + w_g L_g + w_dmon (spectral + 0.1 collapse). For the first `qp_after` epochs
L_q is taken on the network's guess q*; afterwards on the QP layer's output (qp_layer.py: eq. (1)
with the learned row, q* where infeasible, the paper's rule). Adam, lr 1e-3, betas (0.9, 0.999).

Readings: the paper splits "the dataset" 0.6 / 0.3 / 0.1 without saying by what; here by graph (a
tick of a mission), seeded, so that a tick's drones stay together for the GNN. Graphs have N =
the largest team size; smaller ticks (drones that arrived) are padded with absent drones (agent
mask False, no edges, no loss).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from agent.policy.config import STATE_SIZE, PolicyConfig
from agent.policy.dataset import MissionData
from agent.policy.dmon import dmon_losses
from agent.policy.features import build_observation
from agent.policy.losses import collision_loss, trajectory_loss
from agent.policy.model import PolicyNet, adjacency_from_positions
from agent.policy.qp_layer import QPLayer
from agent.projection import Limits
from agent.trajectory import Q_SIZE, BSpline


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 200
    qp_after: int = 50  # epochs_i: L_q on q* before, on the QP layer's output after
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    batch_graphs: int = 8
    split: tuple[float, float, float] = (0.6, 0.3, 0.1)  # train, validation, test
    collision_weight: float = 1.0
    dmon_weight: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_graphs < 1 or not 0 <= self.qp_after:
            raise ValueError(f"need epochs >= 1, batch_graphs >= 1, qp_after >= 0: {self}")
        if len(self.split) != 3 or min(self.split) < 0 or not math.isclose(sum(self.split), 1.0):
            raise ValueError(f"split must be three fractions summing to 1, got {self.split}")


@dataclass(frozen=True, eq=False)
class Graphs:
    """Every graph of a data set as stacked tensors (G graphs of N drone slots)."""

    points: torch.Tensor  # (G, N, m, 3) float32, units of R
    mask: torch.Tensor  # (G, N, m) bool
    state: torch.Tensor  # (G, N, 13)
    positions: torch.Tensor  # (G, N, 3) world frame (the communication graph)
    agent_mask: torch.Tensor  # (G, N) bool: a real drone in that slot
    q_expert: torch.Tensor  # (G, N, 30)
    velocity: torch.Tensor  # (G, N, 3) m/s, the QP's v0
    acceleration: torch.Tensor  # (G, N, 3) m/s^2, the QP's a0
    random_q: torch.Tensor  # (G, N, K, 30)
    random_safe: torch.Tensor  # (G, N, K) bool

    def __len__(self) -> int:
        return self.points.shape[0]

    def take(self, index: torch.Tensor) -> Graphs:
        """The graphs at `index`, their point slots cut to the most any of their drones fills: real
        points come first and padding adds nothing to any output, so this changes no number but
        spares the network most of 1500 slots (a scan here holds ~410 points, a batch's fullest ~820)."""
        picked = {name: getattr(self, name)[index] for name in self.__dataclass_fields__}
        used = max(1, int(picked["mask"].sum(-1).max())) if picked["mask"].numel() else 1
        picked["points"], picked["mask"] = picked["points"][..., :used, :], picked["mask"][..., :used]
        return Graphs(**picked)


def graphs_from_missions(missions: Sequence[MissionData], config: PolicyConfig) -> Graphs:
    """One graph per (mission, tick), drones in id order, padded to the largest team."""
    groups = [(m, np.flatnonzero(m.tick == tick)) for m in missions for tick in np.unique(m.tick)]
    if not groups:
        raise ValueError("no samples: the data set is empty")
    n = max(len(rows) for _, rows in groups)
    k = {m.random_q.shape[1] for m in missions}
    if len(k) != 1:
        raise ValueError(f"missions disagree on the random trajectories per sample: {sorted(k)}")
    (k,) = k
    g, m_pts = len(groups), config.n_points
    out = {
        "points": torch.zeros(g, n, m_pts, 3),
        "mask": torch.zeros(g, n, m_pts, dtype=torch.bool),
        "state": torch.zeros(g, n, STATE_SIZE),
        "positions": torch.full((g, n, 3), 1e6),  # padding drones sit far from everyone
        "agent_mask": torch.zeros(g, n, dtype=torch.bool),
        "q_expert": torch.zeros(g, n, Q_SIZE),
        "velocity": torch.zeros(g, n, 3),
        "acceleration": torch.zeros(g, n, 3),
        "random_q": torch.zeros(g, n, k, Q_SIZE),
        "random_safe": torch.zeros(g, n, k, dtype=torch.bool),
    }
    for gi, (mission, rows) in enumerate(groups):
        for slot, r in enumerate(rows[np.argsort(mission.agent[rows])]):
            obs = build_observation(
                mission.scan(r),
                mission.velocity[r],
                mission.acceleration[r],
                mission.quaternion[r],
                mission.goal[r] - mission.position[r],
                config,
            )
            out["points"][gi, slot], out["mask"][gi, slot], out["state"][gi, slot] = (
                obs.points,
                obs.mask,
                obs.state,
            )
            out["positions"][gi, slot] = torch.from_numpy(mission.position[r])
            out["agent_mask"][gi, slot] = True
            out["q_expert"][gi, slot] = torch.from_numpy(mission.q[r])
            out["velocity"][gi, slot] = torch.from_numpy(mission.velocity[r])
            out["acceleration"][gi, slot] = torch.from_numpy(mission.acceleration[r])
            out["random_q"][gi, slot] = torch.from_numpy(mission.random_q[r].astype(np.float32))
            out["random_safe"][gi, slot] = torch.from_numpy(mission.random_safe[r])
    return Graphs(**out)


def split_indices(n: int, fractions: tuple[float, float, float], seed: int) -> tuple[torch.Tensor, ...]:
    """A seeded permutation of range(n) cut into train / validation / test at the rounded cumulative
    fractions, each part non-empty when n >= 3 (below that, everything trains)."""
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    if n < 3:
        return order, order[:0], order[:0]
    first = min(max(round(fractions[0] * n), 1), n - 2)
    second = min(max(round((fractions[0] + fractions[1]) * n), first + 1), n - 1)
    return order[:first], order[first:second], order[second:]


@dataclass
class Trainer:
    """Holds the model, its QP layer and the optimiser; `epoch` runs one pass."""

    model: PolicyNet
    config: TrainConfig
    qp: QPLayer = field(init=False)
    optimiser: torch.optim.Optimizer = field(init=False)

    def __post_init__(self) -> None:
        c = self.model.config
        limits = Limits(np.asarray(c.v_max), np.asarray(c.a_max))
        self.qp = QPLayer(BSpline(c.horizon), limits, use_constraint=c.use_constraint)
        self.optimiser = torch.optim.Adam(self.model.parameters(), lr=self.config.lr, betas=self.config.betas)

    def losses(self, batch: Graphs, use_qp: bool) -> dict[str, torch.Tensor]:
        """The loss terms of one batch of graphs."""
        c = self.model.config
        adjacency = adjacency_from_positions(batch.positions, c.R)
        adjacency &= batch.agent_mask[:, :, None] & batch.agent_mask[:, None, :]
        out = self.model(batch.points, batch.mask, batch.state, adjacency=adjacency)
        q = out.q_star
        infeasible = torch.zeros((), dtype=torch.long)
        if use_qp:
            real = batch.agent_mask
            projected = self.qp(
                out.q_star[real],
                batch.velocity[real],
                batch.acceleration[real],
                None if out.g is None else out.g[real],
            )
            q = out.q_star.clone()
            q[real] = projected.q.to(q.dtype)
            infeasible = (~projected.feasible).sum()
        terms = {"trajectory": trajectory_loss(q, batch.q_expert, batch.agent_mask)}
        if out.g is not None:
            terms["collision"] = collision_loss(
                out.g, batch.random_q, batch.random_safe, agent_mask=batch.agent_mask
            )
        if out.assignments is not None:
            real = batch.agent_mask
            dmon = dmon_losses(
                out.assignments[real], batch.points[real], batch.mask[real], c.dmon_graph_radius
            )
            terms["dmon"] = dmon.total()
        terms["total"] = (
            terms["trajectory"]
            + self.config.collision_weight * terms.get("collision", torch.zeros(()))
            + self.config.dmon_weight * terms.get("dmon", torch.zeros(()))
        )
        terms["qp_infeasible"] = infeasible
        return terms

    def epoch(self, graphs: Graphs, index: torch.Tensor, epoch: int, train: bool) -> dict[str, float]:
        """One pass over `index` (shuffled when training); mean of each term over the batches."""
        use_qp = epoch >= self.config.qp_after
        if train:
            order = index[
                torch.randperm(len(index), generator=torch.Generator().manual_seed(self.config.seed + epoch))
            ]
        else:
            order = index
        self.model.train(train)
        sums: dict[str, float] = {}
        batches = 0
        for start in range(0, len(order), self.config.batch_graphs):
            batch = graphs.take(order[start : start + self.config.batch_graphs])
            with torch.set_grad_enabled(train):
                terms = self.losses(batch, use_qp)
            if train:
                self.optimiser.zero_grad(set_to_none=True)
                terms["total"].backward()
                self.optimiser.step()
            for name, value in terms.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            batches += 1
        return {name: value / max(batches, 1) for name, value in sums.items()}


Progress = Callable[[int, dict[str, Any]], None]


def train(
    model: PolicyNet,
    graphs: Graphs,
    config: TrainConfig,
    progress: Progress | None = None,
    on_best: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Train for `config.epochs` on the training split; returns one row per epoch (train and
    validation terms, wall time). `on_best` is called whenever the validation total improves (the
    caller saves the checkpoint); the test split is scored once at the end with the model as it is."""
    torch.manual_seed(config.seed)
    train_idx, val_idx, test_idx = split_indices(len(graphs), config.split, config.seed)
    trainer = Trainer(model, config)
    history: list[dict[str, Any]] = []
    best = math.inf
    for epoch in range(config.epochs):
        start = time.perf_counter()
        row: dict[str, Any] = {"epoch": epoch, "qp": epoch >= config.qp_after}
        row["train"] = trainer.epoch(graphs, train_idx, epoch, train=True)
        if len(val_idx):
            row["validation"] = trainer.epoch(graphs, val_idx, epoch, train=False)
        row["wall_s"] = time.perf_counter() - start
        history.append(row)
        score = row.get("validation", row["train"])["total"]
        if score < best:
            best = score
            if on_best is not None:
                on_best(epoch, row)
        if progress is not None:
            progress(epoch, row)
    if len(test_idx):
        history[-1]["test"] = trainer.epoch(graphs, test_idx, config.epochs - 1, train=False)
    return history
