"""Behavioural cloning of the expert (paper, Sec. TRAINING and Algorithm 2), on the batched form.

Each tick of a mission is one graph: its flying drones' observations (features.py), the expert's q
(eq. 8's label) and the random trajectories with their Definition 1 labels (eq. 7's). Loss per
batch of graphs: L_q + w_g L_g + w_dmon (spectral + 0.1 collapse). For the first `qp_after` epochs
L_q is taken on the network's guess q*; afterwards on the QP layer's output (qp_layer.py: eq. (1)
with the learned row, q* where infeasible, the paper's rule). Adam, lr 1e-3, betas (0.9, 0.999).

Readings: the paper splits "the dataset" 0.6 / 0.3 / 0.1 without saying by what; here by mission
(default), seeded, so that neighbouring ticks of one flight never sit on both sides (split by tick,
validation L_q said little about new missions). Graphs have N = the largest team size; smaller ticks
(drones that arrived) are padded with absent drones (agent mask False, no edges, no loss).

Beyond the paper (each switchable in TrainConfig, reasons in docs/decisions.md): L_g is a mean per
labelled sample, not a sum; L_q weighs control points (the three pinned ones are exact after the
projection, so they weigh 0 by default); and each training batch is turned by a random multiple of
90 degrees about the vertical, an exact symmetry of the kinematic setting (equal x and y limits,
vertical gravity), which quadruples the data the network sees.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from agent.policy.config import STATE_SIZE, PolicyConfig
from agent.policy.dataset import MissionData
from agent.policy.dmon import dmon_losses
from agent.policy.features import build_observation, goal_targets
from agent.policy.losses import collision_loss, trajectory_loss
from agent.policy.model import PolicyNet, adjacency_from_positions
from agent.policy.qp_layer import QPLayer
from agent.projection import Limits
from comms.trajectory import Q_SIZE, BSpline

# L_q's weight per control point: 0 for the three pinned by the initial state (the projection sets
# them exactly), then the near-term ones more (the first free point shapes the next 67 ms of flight).
DEFAULT_POINT_WEIGHTS = (0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 1.0, 1.0, 1.0, 1.0)
PAPER_POINT_WEIGHTS = (1.0,) * 10


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 200
    qp_after: int = 50  # epochs_i: L_q on q* before, on the QP layer's output after
    lr: float = 1e-3
    lr_schedule: str = "constant"  # or "cosine": from lr down to lr / 100 over the epochs
    betas: tuple[float, float] = (0.9, 0.999)
    batch_graphs: int = 8
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train, validation, test
    split_by: str = "mission"  # "mission" or "tick" (an earlier reading)
    collision_weight: float = 1.0
    collision_per_sample: bool = True  # L_g as a mean per labelled sample (False: the paper's sum)
    dmon_weight: float = 1.0
    # DMoN's losses on this many of a batch's clouds (evenly spaced among the real ones; batches are
    # shuffled, so an unbiased estimate): its radius graph over a trunk's dense returns has ~100 edges
    # per point, and over all 64 clouds the spectral term was most of a training step's time.
    dmon_clouds: int = 8
    point_weights: tuple[float, ...] = DEFAULT_POINT_WEIGHTS
    augment_yaw: bool = True  # random quarter turns about z per training batch
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_graphs < 1 or not 0 <= self.qp_after:
            raise ValueError(f"need epochs >= 1, batch_graphs >= 1, qp_after >= 0: {self}")
        if len(self.split) != 3 or min(self.split) < 0 or not math.isclose(sum(self.split), 1.0):
            raise ValueError(f"split must be three fractions summing to 1, got {self.split}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if self.split_by not in ("mission", "tick"):
            raise ValueError(f"split_by must be 'mission' or 'tick', got {self.split_by!r}")
        if self.dmon_clouds < 1:
            raise ValueError(f"dmon_clouds must be >= 1, got {self.dmon_clouds}")
        if len(self.point_weights) != 10 or min(self.point_weights) < 0 or sum(self.point_weights) <= 0:
            raise ValueError(
                f"point_weights must be 10 non-negative numbers, not all 0: {self.point_weights}"
            )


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
    mission: torch.Tensor  # (G,) long: index of the graph's mission in the list it was built from
    # (G, N) bool: the drone's label enters L_q. False for padding, and in DAgger rounds for labels
    # that are no fresh expert plan (a refit of what was committed: the learner's own trajectory).
    label_mask: torch.Tensor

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
        "mission": torch.zeros(g, dtype=torch.long),
        "label_mask": torch.zeros(g, n, dtype=torch.bool),
    }
    index_of = {id(m): i for i, m in enumerate(missions)}
    targets = {id(m): _goal_targets(m, config) for m in missions}
    for gi, (mission, rows) in enumerate(groups):
        out["mission"][gi] = index_of[id(mission)]
        for slot, r in enumerate(rows[np.argsort(mission.agent[rows])]):
            obs = build_observation(
                mission.scan(r),
                mission.velocity[r],
                mission.acceleration[r],
                mission.quaternion[r],
                targets[id(mission)][r],
                config,
            )
            out["points"][gi, slot], out["mask"][gi, slot], out["state"][gi, slot] = (
                obs.points,
                obs.mask,
                obs.state,
            )
            out["positions"][gi, slot] = torch.from_numpy(mission.position[r])
            out["agent_mask"][gi, slot] = True
            out["label_mask"][gi, slot] = int(mission.meta.get("round", 0)) == 0 or mission.status[r] == "ok"
            out["q_expert"][gi, slot] = torch.from_numpy(mission.q[r])
            out["velocity"][gi, slot] = torch.from_numpy(mission.velocity[r])
            out["acceleration"][gi, slot] = torch.from_numpy(mission.acceleration[r])
            out["random_q"][gi, slot] = torch.from_numpy(mission.random_q[r].astype(np.float32))
            out["random_safe"][gi, slot] = torch.from_numpy(mission.random_safe[r])
    return Graphs(**out)


def end_point_angles(q: np.ndarray, directions: np.ndarray) -> dict[str, float] | None:
    """How far labels turn from what the network is shown: the angle between each label's end control
    point (axis-major q, ego frame) and a direction per sample; median, 90th percentile, share over 20
    degrees. None without samples (a figure worth reading before training on a data set)."""
    q, directions = np.asarray(q, float), np.asarray(directions, float).reshape(-1, 3)
    if not len(q):
        return None
    end = q.reshape(len(q), 3, q.shape[1] // 3)[:, :, -1]
    cos = np.einsum("ij,ij->i", end, directions) / np.maximum(
        np.linalg.norm(end, axis=1) * np.linalg.norm(directions, axis=1), 1e-12
    )
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {
        "median": float(np.median(angle)),
        "p90": float(np.percentile(angle, 90)),
        "over_20": float(np.mean(angle > 20.0)),
    }


def label_feature_angles(graphs: Graphs) -> dict[str, float] | None:
    """end_point_angles of the labels that enter L_q against the goal feature the network reads."""
    keep = (graphs.agent_mask & graphs.label_mask).numpy()
    return end_point_angles(graphs.q_expert.numpy()[keep], graphs.state[..., 0:3].numpy()[keep])


def _goal_targets(mission: MissionData, config: PolicyConfig) -> np.ndarray:
    """(S, 3) what each sample's goal feature shows, each drone's samples run in tick order."""
    out = np.zeros((len(mission.tick), 3))
    for agent in np.unique(mission.agent):
        rows = np.flatnonzero(mission.agent == agent)
        rows = rows[np.argsort(mission.tick[rows], kind="stable")]
        goals = mission.goal[rows] - mission.position[rows]
        out[rows] = goal_targets([mission.scan(r) for r in rows], goals, config)
    return out


def split_indices(n: int, fractions: tuple[float, float, float], seed: int) -> tuple[torch.Tensor, ...]:
    """A seeded permutation of range(n) cut into train / validation / test at the rounded cumulative
    fractions, each part non-empty when n >= 3 (below that, everything trains)."""
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    if n < 3:
        return order, order[:0], order[:0]
    first = min(max(round(fractions[0] * n), 1), n - 2)
    second = min(max(round((fractions[0] + fractions[1]) * n), first + 1), n - 1)
    return order[:first], order[first:second], order[second:]


def split_graphs(graphs: Graphs, config: TrainConfig) -> tuple[torch.Tensor, ...]:
    """Train / validation / test graph indices: whole missions to each part (split_by "mission",
    split_indices over the missions) or single ticks ("tick")."""
    if config.split_by == "tick":
        return split_indices(len(graphs), config.split, config.seed)
    missions = torch.unique(graphs.mission)
    parts = split_indices(len(missions), config.split, config.seed)
    return tuple(
        torch.nonzero(torch.isin(graphs.mission, missions[part]), as_tuple=True)[0] for part in parts
    )


_QUARTER_TURNS = [
    torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    torch.tensor([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]),
    torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
]

# The drone's attitude as a function of its world-frame acceleration, (n, 3) -> quaternions (n, 4): the
# world's rule in the kinematic setting (world.sim.attitude_from_acceleration). It gives a turned sample
# the attitude the world would have reported for it.
AttitudeFn = Callable[[np.ndarray], np.ndarray]


def turn_graphs(
    batch: Graphs, turns: torch.Tensor, limits: tuple[np.ndarray, np.ndarray], attitude: AttitudeFn
) -> Graphs:
    """Each graph b of `batch` turned by turns[b] quarter turns about +z: points, goals, velocities,
    accelerations and every trajectory rotate; labels (distances) do not change; the quaternion is
    recomputed from the turned acceleration. `limits` = (v_max, a_max) of the features' scaling."""
    rot = torch.stack([_QUARTER_TURNS[int(k) % 4] for k in turns])  # (B, 3, 3)

    def vec(x: torch.Tensor) -> torch.Tensor:  # (B, ..., 3) world vectors
        shape = x.shape
        return (x.reshape(shape[0], -1, 3) @ rot.transpose(1, 2)).reshape(shape)

    def traj(q: torch.Tensor) -> torch.Tensor:  # (B, ..., 30) axis-major
        shape = q.shape
        cp = q.reshape(shape[0], -1, 3, shape[-1] // 3)
        return torch.einsum("bij,bnjk->bnik", rot, cp).reshape(shape)

    v_max, a_max = (torch.as_tensor(x, dtype=torch.float32) for x in limits)
    state = batch.state.clone()
    state[..., 0:3] = vec(batch.state[..., 0:3])
    state[..., 3:6] = vec(batch.state[..., 3:6] * v_max) / v_max
    acc = vec(batch.state[..., 6:9] * a_max)
    state[..., 6:9] = acc / a_max
    quats = attitude(acc.reshape(-1, 3).double().numpy())
    state[..., 9:13] = torch.from_numpy(np.asarray(quats, np.float32)).reshape(state[..., 9:13].shape)
    fields = {name: getattr(batch, name) for name in batch.__dataclass_fields__}
    fields.update(
        points=vec(batch.points),
        state=state,
        positions=vec(batch.positions),
        q_expert=traj(batch.q_expert),
        velocity=vec(batch.velocity),
        acceleration=vec(batch.acceleration),
        random_q=traj(batch.random_q),
    )
    return Graphs(**fields)


@dataclass
class Trainer:
    """Holds the model, its QP layer and the optimiser; `epoch` runs one pass."""

    model: PolicyNet
    config: TrainConfig
    attitude: AttitudeFn | None = None  # needed when config.augment_yaw
    qp: QPLayer = field(init=False)
    optimiser: torch.optim.Optimizer = field(init=False)

    def __post_init__(self) -> None:
        c = self.model.config
        limits = Limits(np.asarray(c.v_max), np.asarray(c.a_max))
        self.qp = QPLayer(BSpline(c.horizon), limits, use_constraint=c.use_constraint)
        self.optimiser = torch.optim.Adam(self.model.parameters(), lr=self.config.lr, betas=self.config.betas)
        self.point_weights = torch.tensor(self.config.point_weights, dtype=torch.float32)
        if self.config.augment_yaw:
            if self.attitude is None:
                raise ValueError("augment_yaw needs the world's attitude rule (Trainer(attitude=...))")
            if c.v_max[0] != c.v_max[1] or c.a_max[0] != c.a_max[1]:
                raise ValueError(
                    f"augment_yaw needs equal x and y limits (a quarter turn swaps them): "
                    f"v_max {c.v_max}, a_max {c.a_max}"
                )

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
        terms = {"trajectory": trajectory_loss(q, batch.q_expert, batch.label_mask, self.point_weights)}
        if out.g is not None:
            terms["collision"] = collision_loss(
                out.g,
                batch.random_q,
                batch.random_safe,
                agent_mask=batch.agent_mask,
                per_sample=self.config.collision_per_sample,
            )
            terms.update(constraint_scores(out.g.detach(), batch))
        if out.assignments is not None:
            real = batch.agent_mask
            clouds = _evenly_spaced(int(real.sum()), self.config.dmon_clouds)
            dmon = dmon_losses(
                out.assignments[real][clouds],
                batch.points[real][clouds],
                batch.mask[real][clouds],
                c.dmon_graph_radius,
            )
            terms["dmon"] = dmon.total()
            terms["assignment_entropy"] = assignment_entropy(out.assignments.detach()[real], batch.mask[real])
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
        c = self.model.config
        limits = (np.asarray(c.v_max), np.asarray(c.a_max))
        turns = torch.Generator().manual_seed(self.config.seed * 7919 + epoch)
        # A bar on stderr while a person watches (off in logs and CI: tqdm's disable=None).
        starts = tqdm(
            range(0, len(order), self.config.batch_graphs),
            desc=f"epoch {epoch + 1} {'train' if train else 'validation'}",
            unit="batch",
            file=sys.stderr,
            disable=None,
            leave=False,
            dynamic_ncols=True,
        )
        for start in starts:
            batch = graphs.take(order[start : start + self.config.batch_graphs])
            if train and self.config.augment_yaw:
                assert self.attitude is not None
                batch = turn_graphs(
                    batch, torch.randint(0, 4, (len(batch),), generator=turns), limits, self.attitude
                )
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


def _evenly_spaced(n: int, k: int) -> torch.Tensor:
    """k indices spread evenly over range(n) (all of them when k >= n)."""
    if k >= n:
        return torch.arange(n)
    return torch.linspace(0, n - 1, k).round().long()


def constraint_scores(g: torch.Tensor, batch: Graphs) -> dict[str, torch.Tensor]:
    """How the learned row g^T q <= 0 sorts the labelled random trajectories (sign accuracy, and the
    base rate: the share of safe ones, what "always safe" would score) and how often it rejects the
    expert's own plan (g^T q_expert > 0)."""
    real = batch.agent_mask
    score = (g.unsqueeze(-2) * batch.random_q).sum(-1)[real]  # (drones, K)
    safe = batch.random_safe[real]
    expert = (g * batch.q_expert).sum(-1)[batch.label_mask]
    return {
        "g_sign_accuracy": ((score <= 0) == safe).float().mean(),
        "g_base_rate": safe.float().mean(),
        "g_rejects_expert": (expert > 0).float().mean(),
    }


def assignment_entropy(assignments: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean entropy (nats) of the DMoN assignment rows of present points; log(51) = 3.93 is uniform."""
    rows = assignments[mask]
    return -(rows * rows.clamp_min(1e-12).log()).sum(-1).mean() if len(rows) else rows.new_zeros(())


Progress = Callable[[int, dict[str, Any]], None]


# Closed-loop check of the model as it is now: flies held-back missions and returns at least
# {"successes": missions succeeded, "reached": drones that reached their goal} (launch/train.py runs
# launch/evaluate.py's in-process sweep).
ClosedLoop = Callable[[int], dict[str, Any]]
# Called after every epoch with everything a resumed run needs (model and optimiser state, epoch,
# history, best score so far); the caller writes it to disk.
Snapshot = Callable[[dict[str, Any]], None]


def learning_rate(config: TrainConfig, epoch: int) -> float:
    """The epoch's learning rate: constant, or a cosine from lr to lr / 100 over the epochs."""
    if config.lr_schedule == "constant" or config.epochs == 1:
        return config.lr
    low = config.lr / 100
    return low + 0.5 * (config.lr - low) * (1 + math.cos(math.pi * epoch / (config.epochs - 1)))


def selection_key(row: dict[str, Any]) -> tuple[float, ...]:
    """What model selection maximises: closed-loop missions succeeded, then drones that reached their
    goal, then minus the validation L_q (the validation total when there is no closed loop)."""
    split = row.get("validation", row["train"])
    closed = row.get("closed_loop")
    if closed is None:
        return (-split["trajectory"],)
    return (float(closed["successes"]), float(closed["reached"]), -split["trajectory"])


def train(
    model: PolicyNet,
    graphs: Graphs,
    config: TrainConfig,
    progress: Progress | None = None,
    on_best: Callable[[int, dict[str, Any]], None] | None = None,
    closed_loop: ClosedLoop | None = None,
    eval_every: int = 5,
    attitude: AttitudeFn | None = None,
    resume: dict[str, Any] | None = None,
    snapshot: Snapshot | None = None,
) -> list[dict[str, Any]]:
    """Train for `config.epochs` on the training split; returns one row per epoch (train and
    validation terms, closed-loop figures on evaluation epochs, wall time). Model selection: with
    `closed_loop`, every `eval_every` epochs (and at the last) the model flies and `on_best` is called
    when `selection_key` improves; without, on every epoch's validation L_q. The test split is scored
    once at the end with the model as it is. `resume` (a `snapshot` payload) continues a run."""
    torch.manual_seed(config.seed)
    train_idx, val_idx, test_idx = split_graphs(graphs, config)
    trainer = Trainer(model, config, attitude=attitude)
    history: list[dict[str, Any]] = []
    best: tuple[float, ...] | None = None
    first = 0
    if resume is not None:
        trainer.optimiser.load_state_dict(resume["optimiser"])
        history = list(resume["history"])
        best = tuple(resume["best"]) if resume["best"] is not None else None
        first = int(resume["epoch"]) + 1
    for epoch in range(first, config.epochs):
        start = time.perf_counter()
        lr = learning_rate(config, epoch)
        for group in trainer.optimiser.param_groups:
            group["lr"] = lr
        row: dict[str, Any] = {"epoch": epoch, "qp": epoch >= config.qp_after, "lr": lr}
        row["train"] = trainer.epoch(graphs, train_idx, epoch, train=True)
        if len(val_idx):
            row["validation"] = trainer.epoch(graphs, val_idx, epoch, train=False)
        row["wall_s"] = time.perf_counter() - start
        evaluating = closed_loop is not None and ((epoch + 1) % eval_every == 0 or epoch == config.epochs - 1)
        if evaluating:
            assert closed_loop is not None
            t_eval = time.perf_counter()
            row["closed_loop"] = closed_loop(epoch)
            row["closed_loop"]["wall_s"] = time.perf_counter() - t_eval
        history.append(row)
        if closed_loop is None or evaluating:
            key = selection_key(row)
            if best is None or key > best:
                best = key
                if on_best is not None:
                    on_best(epoch, row)
        if progress is not None:
            progress(epoch, row)
        if snapshot is not None:
            snapshot(
                {
                    "epoch": epoch,
                    "history": history,
                    "best": None if best is None else list(best),
                    "model": {k: v.detach().clone() for k, v in model.state_dict().items()},
                    "optimiser": trainer.optimiser.state_dict(),
                }
            )
    if len(test_idx) and history:
        history[-1]["test"] = trainer.epoch(graphs, test_idx, config.epochs - 1, train=False)
    return history
