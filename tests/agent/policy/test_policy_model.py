"""PolicyNet: the batched (centralised) and per-agent (distributed) forms give the same numbers under
unit-delay messaging, for the paper's network and every ablation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.config import PolicyConfig, default_config
from agent.policy.dmon import dmon_losses
from agent.policy.features import Observation, build_observation, stack_observations
from agent.policy.losses import collision_loss, trajectory_loss
from agent.policy.model import PolicyNet, adjacency_from_positions

BASE = default_config().replace(n_points=48)
CONFIGS = {
    "paper": BASE,
    "no_gnn": BASE.replace(gnn=False),
    "no_opt": BASE.replace(use_constraint=False),
    "no_dmon": BASE.replace(point_encoder="pointnet_maxpool"),
    "pointnet2": BASE.replace(point_encoder="pointnet2_maxpool", pointnet2_centroids=8, pointnet2_samples=8),
    "literal_codec": BASE.replace(self_through_codec=True),
    "residual_maxpool": BASE.replace(point_encoder="pointnet_maxpool", q_residual=True, q_scale=2.0),
    "no_acceleration": BASE.replace(use_acceleration=False, q_residual=True),
}

# Positions (m) of 6 drones over 4 ticks, R = 4. Drone 5 is always alone; 0-1 are neighbours until
# tick 2 (lost); 2-3 become neighbours at tick 2 (gained); 3-4 meet at tick 1 and part at tick 3.
POSITIONS = np.array(
    [
        [[0, 0, 0], [2, 0, 0], [0, 10, 0], [7, 10, 0], [7, 16, 0], [40, 40, 40]],
        [[0, 0, 0], [3, 0, 0], [0, 10, 0], [6, 10, 0], [7, 13, 0], [40, 40, 40]],
        [[0, 0, 0], [5, 0, 0], [0, 10, 0], [3, 10, 0], [6, 13, 0], [40, 40, 40]],
        [[0, 0, 0], [9, 0, 0], [0, 10, 0], [2, 10, 0], [8, 16, 0], [40, 40, 40]],
    ],
    dtype=np.float32,
)


def _random_obs(rng: np.random.Generator, cfg: PolicyConfig, n_pts: int) -> Observation:
    pts = rng.uniform(-4, 4, size=(n_pts, 3))
    return build_observation(
        pts, rng.uniform(-3, 3, 3), rng.uniform(-9, 9, 3), rng.normal(size=4), rng.uniform(-20, 20, 3), cfg
    )


def _net(cfg: PolicyConfig, seed: int = 0) -> PolicyNet:
    torch.manual_seed(seed)
    net = PolicyNet(cfg).eval()
    if hasattr(net.point_encoder, "tnet"):  # leave the identity start: make T a real transform
        torch.nn.init.normal_(net.point_encoder.tnet.out.weight, std=0.05)
    return net


def _neighbours(positions: np.ndarray, radius: float) -> list[list[int]]:
    adj = adjacency_from_positions(torch.tensor(positions)[None], radius)[0]
    return [adj[i].nonzero().flatten().tolist() for i in range(positions.shape[0])]


def test_scenario_exercises_lost_gained_and_isolated_neighbours() -> None:
    nbrs = [_neighbours(p, 4.0) for p in POSITIONS]
    assert all(n[5] == [] for n in nbrs)  # isolated throughout
    assert 1 in nbrs[1][0] and 1 not in nbrs[2][0]  # lost
    assert 3 not in nbrs[1][2] and 3 in nbrs[2][2]  # gained
    assert 4 in nbrs[1][3] and 4 not in nbrs[3][3]  # met then parted


@pytest.mark.parametrize("name", list(CONFIGS))
def test_batched_equals_distributed_under_unit_delay(name: str) -> None:
    cfg = CONFIGS[name]
    net = _net(cfg)
    rng = np.random.default_rng(0)
    n_ticks, n = POSITIONS.shape[:2]
    L, G = cfg.n_message_layers, cfg.G
    # A second graph in the batch, a dense random cluster (several neighbours each, so attention has
    # something to weigh), also checks that graphs do not leak into each other.
    other_positions = rng.uniform(-2.5, 2.5, size=(n_ticks, n, 3)).astype(np.float32)
    assert max(len(nb) for t in range(n_ticks) for nb in _neighbours(other_positions[t], cfg.R)) >= 4
    counts = [0, 1, 5, 30, 48, 60]  # an empty scan, a single point, partial, full and over-full scans
    prev_c = torch.randn(2, n, L, G)  # messages of "tick -1", as if drones had flown before
    prev_d = [{i: prev_c[0, i].clone() for i in range(n)}, {i: prev_c[1, i].clone() for i in range(n)}]
    with torch.inference_mode():
        for t in range(n_ticks):
            obs = [[_random_obs(rng, cfg, counts[(i + t + gi) % n]) for i in range(n)] for gi in range(2)]
            points, mask, state = stack_observations(obs)
            positions = torch.tensor(np.stack([POSITIONS[t], other_positions[t]]))
            batch = net(points, mask, state, positions=positions, previous_messages=prev_c if L else None)
            for gi, pos in enumerate((POSITIONS[t], other_positions[t])):
                outgoing = {}
                for i, nbrs in enumerate(_neighbours(pos, cfg.R)):
                    heard = {j: prev_d[gi][j] for j in nbrs}
                    out = net.forward_agent(obs[gi][i], heard)
                    torch.testing.assert_close(out.q_star, batch.q_star[gi, i], rtol=0, atol=1e-5)
                    if cfg.use_constraint:
                        torch.testing.assert_close(out.g, batch.g[gi, i], rtol=0, atol=1e-5)
                    else:
                        assert out.g is None and batch.g is None
                    assert out.outgoing.shape == (L, G)
                    torch.testing.assert_close(out.outgoing, batch.messages[gi, i], rtol=0, atol=1e-5)
                    outgoing[i] = out.outgoing
                prev_d[gi] = outgoing
            prev_c = batch.messages


def test_unit_delay_uses_the_previous_messages_not_the_current_ones() -> None:
    cfg = CONFIGS["paper"]
    net = _net(cfg)
    rng = np.random.default_rng(1)
    obs = [_random_obs(rng, cfg, 20) for _ in range(2)]
    with torch.inference_mode():
        a = net.forward_agent(obs[0], {1: torch.randn(5, 5)})
        b = net.forward_agent(obs[0], {1: torch.randn(5, 5), 2: torch.randn(5, 5)})
        alone = net.forward_agent(obs[0], {})
        silent = net.forward_agent(obs[0], {1: torch.zeros(5, 5)})
    assert (a.q_star - b.q_star).abs().max() > 1e-4  # what was heard matters ...
    torch.testing.assert_close(a.outgoing[0], b.outgoing[0])  # ... but not for layer 0's own message
    assert (a.q_star - alone.q_star).abs().max() > 1e-4
    # A neighbour whose messages are all zero contributes the zero vector, like no neighbour at all.
    torch.testing.assert_close(silent.q_star, alone.q_star)


def test_same_tick_messages_couple_neighbours_only() -> None:
    cfg = CONFIGS["paper"]
    net = _net(cfg)
    rng = np.random.default_rng(2)
    obs = [_random_obs(rng, cfg, 30) for _ in range(3)]
    positions = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [20.0, 0, 0]]])
    with torch.inference_mode():
        before = net(*stack_observations([obs]), positions=positions)
        obs[1] = _random_obs(rng, cfg, 30)  # drone 1 sees something else
        after = net(*stack_observations([obs]), positions=positions)
    assert (before.q_star[0, 0] - after.q_star[0, 0]).abs().max() > 1e-4  # its neighbour reacts
    torch.testing.assert_close(before.q_star[0, 2], after.q_star[0, 2])  # a drone out of range does not


def test_padded_slots_are_inert_in_the_batched_form() -> None:
    cfg = CONFIGS["paper"]
    net = _net(cfg)
    rng = np.random.default_rng(3)
    points, mask, state = stack_observations([[_random_obs(rng, cfg, 10) for _ in range(2)]])
    garbage = points.clone()
    garbage[~mask] = torch.randn(int((~mask).sum()), 3) * 50
    adjacency = torch.ones(1, 2, 2, dtype=torch.bool)
    with torch.inference_mode():
        a = net(points, mask, state, adjacency=adjacency)
        b = net(garbage, mask, state, adjacency=adjacency)
    torch.testing.assert_close(a.q_star, b.q_star)
    torch.testing.assert_close(a.g, b.g)
    assert (b.assignments[~mask] == 0).all()


def test_training_form_reaches_every_parameter() -> None:
    cfg = CONFIGS["paper"]
    net = _net(cfg).train()
    rng = np.random.default_rng(4)
    points, mask, state = stack_observations(
        [[_random_obs(rng, cfg, 40) for _ in range(3)] for _ in range(2)]
    )
    positions = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]]).expand(2, 3, 3)
    out = net(points, mask, state, positions=positions)
    q_target = torch.randn_like(out.q_star)
    q_hat = torch.randn(2, 3, 8, 30)
    safe = torch.rand(2, 3, 8) > 0.5
    loss = trajectory_loss(out.q_star, q_target) + collision_loss(out.g, q_hat, safe)
    loss = loss + dmon_losses(out.assignments, points, mask, cfg.dmon_graph_radius).total()
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert missing == []
    assert all(p.grad.abs().sum() > 0 for p in net.parameters())


def test_bad_inputs_are_rejected() -> None:
    cfg = CONFIGS["paper"]
    net = _net(cfg)
    rng = np.random.default_rng(5)
    obs = [_random_obs(rng, cfg, 5) for _ in range(2)]
    points, mask, state = stack_observations([obs])
    with pytest.raises(ValueError, match="positions or adjacency"):
        net(points, mask, state)
    with pytest.raises(ValueError, match="previous_messages"):
        net(points, mask, state, positions=torch.zeros(1, 2, 3), previous_messages=torch.zeros(1, 2, 4, 5))
    with pytest.raises(ValueError, match="neighbour messages"):
        net.forward_agent(obs[0], {1: torch.zeros(4, 5)})
    with pytest.raises(ValueError, match="points"):
        net(points[0], mask, state, positions=torch.zeros(1, 2, 3))


def test_residual_output_is_constant_velocity_flight_plus_the_scaled_branch() -> None:
    from comms.trajectory import BSpline, control_points_from_q

    cfg = BASE.replace(q_residual=True, q_scale=2.0)
    net = _net(cfg)
    state = torch.zeros(1, 1, 13)
    state[..., 3:6] = torch.tensor([0.5, -0.2, 0.1])  # velocity / v_max
    raw = torch.zeros(1, 1, 30)
    cp = control_points_from_q(net.output_q(raw, state)[0, 0].double().numpy())
    spline = BSpline(cfg.horizon)
    velocity = np.array([0.5, -0.2, 0.1]) * np.array(cfg.v_max)
    times = np.linspace(0.0, cfg.horizon, 7)
    np.testing.assert_allclose(spline.evaluate(cp, times), times[:, None] * velocity, atol=1e-5)
    raw[..., 5] = 1.0
    assert float(net.output_q(raw, state)[0, 0, 5] - net.output_q(raw * 0, state)[0, 0, 5]) == 2.0


def test_goal_based_residual_starts_from_the_direct_planners_ramp() -> None:
    from agent.planners.direct import DirectPlanner

    cfg = BASE.replace(q_residual=True, q_base="goal", q_scale=2.0)
    net = _net(cfg)
    goal = np.array([0.6, -0.5, 0.2])  # the goal feature: goal (or aim) on the R-sphere / R
    state = torch.zeros(1, 1, 13)
    state[..., 0:3] = torch.tensor(goal, dtype=torch.float32)
    state[..., 3:6] = torch.tensor([0.5, -0.2, 0.1])  # a velocity the goal base ignores
    q = net.output_q(torch.zeros(1, 1, 30), state)[0, 0].double().numpy()
    direct_ramp = DirectPlanner._ramp_to(goal * cfg.R)
    np.testing.assert_allclose(q, direct_ramp, atol=1e-5)
    with pytest.raises(ValueError, match="q_base"):
        BASE.replace(q_base="straight")


def test_the_goal_based_residual_fades_out_near_the_goal() -> None:
    cfg = BASE.replace(q_residual=True, q_base="goal", q_scale=2.0, q_goal_fade_m=1.0)
    net = _net(cfg)
    raw = torch.ones(1, 1, 30)
    for distance, authority in ((0.25, 0.25), (0.5, 0.5), (3.0, 1.0)):
        state = torch.zeros(1, 1, 13)
        state[..., 0] = distance / cfg.R
        with_branch = net.output_q(raw, state) - net.output_q(torch.zeros_like(raw), state)
        torch.testing.assert_close(with_branch, torch.full_like(raw, 2.0 * authority))
    with pytest.raises(ValueError, match="q_goal_fade_m"):
        BASE.replace(q_goal_fade_m=-1.0)


def test_kaiming_init_wakes_up_the_scan_features() -> None:
    from agent.policy.model import kaiming_init_

    rng = np.random.default_rng(0)
    obs = [[_random_obs(rng, BASE, 40)] for _ in range(6)]
    points, mask, _ = stack_observations(obs)
    spread = []
    for init in (False, True):
        net = _net(BASE)
        if init:
            assert kaiming_init_(net) > 0
        with torch.no_grad():
            spread.append(float(net.summarise_points(points / 4, mask).pooled.std(0).mean()))
    assert spread[1] > 3 * spread[0], spread


def test_without_the_acceleration_input_the_network_cannot_read_it() -> None:
    cfg = BASE.replace(use_acceleration=False, q_residual=True)
    net = _net(cfg)
    rng = np.random.default_rng(1)
    points, mask, state = stack_observations([[_random_obs(rng, cfg, 30) for _ in range(2)]])
    other = state.clone()
    other[..., 6:13] = torch.randn_like(other[..., 6:13])  # another acceleration and attitude
    with torch.no_grad():
        a = net(points, mask, state, adjacency=torch.ones(1, 2, 2, dtype=torch.bool))
        b = net(points, mask, other, adjacency=torch.ones(1, 2, 2, dtype=torch.bool))
    torch.testing.assert_close(a.q_star, b.q_star)
    changed = state.clone()
    changed[..., 3] += 0.5  # the velocity is still read
    with torch.no_grad():
        c = net(points, mask, changed, adjacency=torch.ones(1, 2, 2, dtype=torch.bool))
    assert not torch.allclose(a.q_star, c.q_star)
