"""PolicyNet: the paper's network (Fig. "neural network architecture deployed on each drone") in two
forms that share one set of weights: batched over B graphs of N drones (training, fast sweeps) and
per agent (`forward_agent`, what one drone process runs with its neighbours' messages).

Inputs come from features.py; the QP of eq. (1) follows (qp_layer.py in training, agent/projection.py
at run time). Message layers are numbered k = 0, 1, 2 (trajectory branch) then 3, 4 (collision).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import nn

from agent.policy.config import Q_SIZE, STATE_SIZE, PolicyConfig
from agent.policy.dmon import DMoNPooling
from agent.policy.features import Observation
from agent.policy.magat import MAGATLayer, MLPLayer
from agent.policy.pointnet import PointNet, masked_max, segment_max
from agent.policy.pointnet2 import PointNet2
from comms.trajectory import BSpline


class BatchOutput(NamedTuple):
    q_star: torch.Tensor  # (B, N, 30) axis-major, ego frame, metres
    g: torch.Tensor | None  # (B, N, 30) collision coefficients; None when use_constraint is False
    messages: torch.Tensor  # (B, N, L, G): what each drone sends this tick, layer by layer
    assignments: torch.Tensor | None  # (B, N, m, k) DMoN soft assignments (for dmon_losses), or None


class AgentOutput(NamedTuple):
    q_star: torch.Tensor  # (30,)
    g: torch.Tensor | None  # (30,) or None when use_constraint is False
    outgoing: torch.Tensor  # (L, G): this drone's messages for this tick


class PointSummary(NamedTuple):
    traj: torch.Tensor  # (..., S): 51 DMoN cluster values, or the pooled 256 in the max-pool ablations
    pooled: torch.Tensor  # (..., 256): global max-pool, the collision branch's input
    assignments: torch.Tensor | None


def adjacency_from_positions(positions: torch.Tensor, radius: float) -> torch.Tensor:
    """A_ij = ||r_i - r_j|| <= R and i != j (the paper's N_i), positions (B, N, 3) -> (B, N, N) bool."""
    n = positions.shape[-2]
    close = torch.cdist(positions, positions) <= radius
    return close & ~torch.eye(n, dtype=torch.bool, device=positions.device)


def kaiming_init_(model: PolicyNet) -> int:
    """He initialisation (normal, fan-in, zero bias) of every layer followed by a ReLU: the point
    encoder's convolutions and T-Net layers (not its zero-initialised output) and the GNN filters with
    a ReLU. torch's default Linear init shrinks the signal about 1.7x per ReLU layer, and with points
    in units of R the pooled scan features came out ~0.07 and varied 0.026 between scans against the
    state's ~0.3: the branches started out blind to the scan. Returns the layers changed."""
    layers = [m for m in model.point_encoder.modules() if isinstance(m, nn.Linear)]
    if isinstance(model.point_encoder, PointNet):
        layers.remove(model.point_encoder.tnet.out)
    for layer in [*model.traj_layers, *model.collision_layers]:
        if getattr(layer, "final_relu", True):
            layers.append(layer.graph_filter if isinstance(layer, MAGATLayer) else layer.linear)
    with torch.no_grad():
        for layer in layers:
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            nn.init.zeros_(layer.bias)
    return len(layers)


class PolicyNet(nn.Module):
    """Collision branch: masked global max-pool (256) -> GNN 512 -> GNN 256 -> Linear -> g (30).
    Trajectory branch: DMoN's 51 cluster values + 13 localisation numbers (64) -> GNN 512 -> GNN 256
    -> GNN 30 (no final ReLU) -> q* (30). Ablations via PolicyConfig (gnn, use_constraint,
    point_encoder).

    Unit delay (Gama et al., 2022): at tick t, layer k of drone i aggregates e_k(x_j(t-1)), the
    messages its neighbours sent at t-1, while attending with its own e_k(x_i(t)); so all L messages
    of a tick can be sent at once, after the drone's own forward pass.
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        if c.point_encoder == "pointnet2_maxpool":
            self.point_encoder: nn.Module = PointNet2(
                c.pointnet2_centroids, c.pointnet2_radius, c.pointnet2_samples, c.pointnet2_widths
            )
        else:
            self.point_encoder = PointNet(c.pointnet_widths, c.tnet_widths, c.tnet_fc_widths)
        self.dmon = (
            DMoNPooling(c.point_feature_dim, c.n_clusters) if c.point_encoder == "pointnet_dmon" else None
        )
        self.traj_layers = self._layers(c.traj_input_dim, c.traj_widths, last_relu=False)
        if c.use_constraint:
            self.collision_layers = self._layers(c.point_feature_dim, c.collision_widths, last_relu=True)
            self.collision_head: nn.Linear | None = nn.Linear(c.collision_widths[-1], Q_SIZE)
        else:
            self.collision_layers = nn.ModuleList()
            self.collision_head = None
        greville = torch.tensor(BSpline(c.horizon).greville, dtype=torch.float32)
        self.register_buffer("greville", greville, persistent=False)
        ramp = torch.linspace(0.0, 1.0, greville.numel(), dtype=torch.float32)
        self.register_buffer("ramp", ramp, persistent=False)
        self.register_buffer("v_max", torch.tensor(c.v_max, dtype=torch.float32), persistent=False)
        seen = torch.ones(STATE_SIZE)
        if not c.use_acceleration:
            seen[6:] = 0.0  # acceleration (3) and quaternion (4)
        self.register_buffer("state_seen", seen, persistent=False)

    def _layers(self, in_dim: int, widths: tuple[int, ...], last_relu: bool) -> nn.ModuleList:
        c = self.config
        layers = nn.ModuleList()
        for i, width in enumerate(widths):
            relu = last_relu or i < len(widths) - 1
            if c.gnn:
                layers.append(
                    MAGATLayer(
                        in_dim, width, c.G, c.codec_hidden, relu, c.self_through_codec, c.attention_slope
                    )
                )
            else:
                layers.append(MLPLayer(in_dim, width, relu))
            in_dim = width
        return layers

    @property
    def n_message_layers(self) -> int:
        return self.config.n_message_layers

    # ------------------------------------------------------------------ shared pieces

    def summarise_points(self, points: torch.Tensor, mask: torch.Tensor | None) -> PointSummary:
        """Point encoder + pooling: points (..., m, 3), mask (..., m) or None (all present). With a
        mask, PointNet runs on the present points only (packed; the same numbers as the padded form)."""
        if mask is not None and isinstance(self.point_encoder, PointNet):
            return self._summarise_packed(points, mask)
        if isinstance(self.point_encoder, PointNet2):
            features, cmask = self.point_encoder(points, mask)
            pooled = masked_max(features, cmask)
            return PointSummary(pooled, pooled, None)
        features = self.point_encoder(points, mask).features
        pooled = masked_max(features, mask)
        if self.dmon is None:
            return PointSummary(pooled, pooled, None)
        values, assignments = self.dmon(features, mask)
        return PointSummary(values, pooled, assignments)

    def _summarise_packed(self, points: torch.Tensor, mask: torch.Tensor) -> PointSummary:
        lead, m = mask.shape[:-1], mask.shape[-1]
        flat_mask = mask.reshape(-1, m)
        n_clouds = flat_mask.shape[0]
        cloud, slot = flat_mask.nonzero(as_tuple=True)
        packed = points.reshape(n_clouds, m, 3)[cloud, slot]
        features = self.point_encoder.forward_packed(packed, cloud, n_clouds).features
        pooled = segment_max(features, cloud, n_clouds).reshape(*lead, -1)
        if self.dmon is None:
            return PointSummary(pooled, pooled, None)
        values, assigned = self.dmon.forward_packed(features, cloud, n_clouds)
        assignments = assigned.new_zeros(n_clouds, m, assigned.shape[-1]).index_put((cloud, slot), assigned)
        return PointSummary(values.reshape(*lead, -1), pooled, assignments.reshape(*lead, m, -1))

    def output_q(self, raw: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """q* from the trajectory branch's output (..., 30): scaled, plus, when q_residual, flight at the
        current velocity (q_base "velocity": state's normalised velocity times v_max at the Greville
        times) or the even ramp to the goal feature (q_base "goal": `direct`'s guess beyond reach),
        axis-major."""
        c = self.config
        q = raw * c.q_scale if c.q_scale != 1.0 else raw
        if c.q_residual and c.q_base == "goal":
            goal = state[..., 0:3] * c.R  # m, the goal feature is the goal (or aim) on the R-sphere / R
            if c.q_goal_fade_m > 0:  # the branch fades out near the goal (PolicyConfig.q_goal_fade_m)
                q = q * (goal.norm(dim=-1, keepdim=True) / c.q_goal_fade_m).clamp(max=1.0)
            q = q + (goal.unsqueeze(-1) * self.ramp).flatten(-2)
        elif c.q_residual:
            velocity = state[..., 3:6] * self.v_max  # m/s
            q = q + (velocity.unsqueeze(-1) * self.greville).flatten(-2)
        return q

    def _branch_inputs(
        self, summary: PointSummary, state: torch.Tensor
    ) -> list[tuple[torch.Tensor, nn.ModuleList]]:
        if not self.config.use_acceleration:
            state = state * self.state_seen
        branches = [(torch.cat([summary.traj, state], dim=-1), self.traj_layers)]
        if self.collision_head is not None:
            branches.append((summary.pooled, self.collision_layers))
        return branches

    # ------------------------------------------------------------------ batched / centralised form

    def forward(
        self,
        points: torch.Tensor,
        mask: torch.Tensor,
        state: torch.Tensor,
        positions: torch.Tensor | None = None,
        adjacency: torch.Tensor | None = None,
        previous_messages: torch.Tensor | None = None,
    ) -> BatchOutput:
        """B graphs of N drones: points (B, N, m, 3), mask (B, N, m), state (B, N, 13).

        The communication graph is `adjacency` (B, N, N) bool (A_ij: i hears j; the diagonal is
        ignored) or, if None, built from `positions` (B, N, 3) as distance <= R. To model a drone
        that is absent or silent, clear its row and column.
        `previous_messages` (B, N, L, G): the messages of the previous tick (BatchOutput.messages of
        that call), giving unit-delay semantics; None aggregates same-tick messages (training).
        """
        c = self.config
        if points.dim() != 4 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, m, 3), got {tuple(points.shape)}")
        b, n = points.shape[:2]
        if mask.shape != points.shape[:3] or state.shape != (b, n, STATE_SIZE):
            raise ValueError(
                f"mask must be (B, N, m) and state (B, N, {STATE_SIZE}); "
                f"got {tuple(mask.shape)}, {tuple(state.shape)}"
            )
        n_layers = c.n_message_layers
        if c.gnn:
            if adjacency is None:
                if positions is None:
                    raise ValueError("the GNN needs the communication graph: pass positions or adjacency")
                adjacency = adjacency_from_positions(positions, c.R)
            elif adjacency.shape != (b, n, n):
                raise ValueError(f"adjacency must be (B, N, N) = {(b, n, n)}, got {tuple(adjacency.shape)}")
            adjacency = adjacency.to(torch.bool) & ~torch.eye(n, dtype=torch.bool, device=points.device)
            if previous_messages is not None and previous_messages.shape != (b, n, n_layers, c.G):
                raise ValueError(
                    f"previous_messages must be (B, N, L, G) = {(b, n, n_layers, c.G)}, "
                    f"got {tuple(previous_messages.shape)}"
                )

        summary = self.summarise_points(points, mask)
        outputs, messages = [], []
        k = 0
        for x, layers in self._branch_inputs(summary, state):
            for layer in layers:
                if isinstance(layer, MAGATLayer):
                    own = layer.encode(x)
                    heard = own if previous_messages is None else previous_messages[:, :, k]
                    aggregated = layer.aggregate(own, heard.unsqueeze(1), adjacency)
                    x = layer.combine(x, own, aggregated)
                    messages.append(own)
                    k += 1
                else:
                    x = layer(x)
            outputs.append(x)
        q_star = self.output_q(outputs[0], state)
        g = self.collision_head(outputs[1]) if self.collision_head is not None else None
        stacked = torch.stack(messages, dim=2) if messages else points.new_zeros(b, n, 0, c.G)
        return BatchOutput(q_star, g, stacked, summary.assignments)

    # ------------------------------------------------------------------ distributed / per-agent form

    def forward_agent(self, obs: Observation, neighbour_messages: Mapping[int, torch.Tensor]) -> AgentOutput:
        """One drone's tick: its observation and the (L, G) messages its neighbours sent last tick,
        keyed by drone id (the neighbourhood is exactly the keys given). Returns q* (30,), g (30,)
        (None without the collision branch) and the (L, G) messages to send.

        Padded points are cut off before the point encoder (they are inert in the batched form too),
        so the work is proportional to the number of real points.
        """
        c = self.config
        n_layers = c.n_message_layers
        ids = sorted(neighbour_messages)
        if ids and n_layers:
            heard = torch.stack([torch.as_tensor(neighbour_messages[i], dtype=obs.state.dtype) for i in ids])
            if heard.shape[1:] != (n_layers, c.G):
                raise ValueError(
                    f"neighbour messages must be (L, G) = {(n_layers, c.G)}, got {tuple(heard.shape[1:])}"
                )
        else:
            heard = obs.state.new_zeros(0, n_layers, c.G)

        # Padded slots have mask False and sit after the real points; dropping them is exact.
        points = obs.points[obs.mask]
        return self.agent_layers(self.summarise_points(points, None), obs.state, heard)

    def agent_layers(self, summary: PointSummary, state: torch.Tensor, heard: torch.Tensor) -> AgentOutput:
        """The GNN part of forward_agent: branch inputs -> layers -> heads, with heard (n, L, G) the
        stacked neighbour messages (any order: attention is permutation-invariant)."""
        c = self.config
        outputs, outgoing = [], []
        k = 0
        for x, layers in self._branch_inputs(summary, state):
            for layer in layers:
                if isinstance(layer, MAGATLayer):
                    own = layer.encode(x)
                    x = layer.combine(x, own, layer.aggregate(own, heard[:, k]))
                    outgoing.append(own)
                    k += 1
                else:
                    x = layer(x)
            outputs.append(x)
        g = self.collision_head(outputs[1]) if self.collision_head is not None else None
        out_msgs = torch.stack(outgoing) if outgoing else state.new_zeros(0, c.G)
        return AgentOutput(self.output_q(outputs[0], state), g, out_msgs)
