"""NumpyAgentLayers (agent/policy/numpy_layers.py), what an agent runs after PointNet: the batched torch
form's numbers within 1e-5 under unit-delay messaging, for the paper's network and every ablation,
with no neighbour, one, and several; and it reads the model's own weights (no copy)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.policy.features import stack_observations
from agent.policy.numpy_layers import NumpyAgentLayers
from tests.agent.policy.test_policy_model import CONFIGS, POSITIONS, _neighbours, _net, _random_obs


def _agent(net, layers, obs, heard: dict[int, torch.Tensor]):
    L, G = net.config.n_message_layers, net.config.G
    with torch.inference_mode():
        summary = net.summarise_points(obs.points[obs.mask], None)
    empty = np.zeros((0, L, G), np.float32)
    stacked = np.stack([heard[j].numpy() for j in sorted(heard)]) if heard else empty
    return layers(summary.traj.numpy(), summary.pooled.numpy(), obs.state.numpy(), stacked)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_numpy_layers_equal_the_batched_form_under_unit_delay(name: str) -> None:
    cfg = CONFIGS[name]
    net = _net(cfg)
    layers = NumpyAgentLayers(net)
    rng = np.random.default_rng(1)
    n_ticks, n = POSITIONS.shape[:2]
    L, G = cfg.n_message_layers, cfg.G
    other_positions = rng.uniform(-2.5, 2.5, size=(n_ticks, n, 3)).astype(np.float32)
    counts = [0, 1, 5, 30, 48, 60]
    prev = torch.randn(2, n, L, G)
    seen_neighbours = set()
    with torch.inference_mode():
        for t in range(n_ticks):
            obs = [[_random_obs(rng, cfg, counts[(i + t + gi) % n]) for i in range(n)] for gi in range(2)]
            points, mask, state = stack_observations(obs)
            positions = torch.tensor(np.stack([POSITIONS[t], other_positions[t]]))
            batch = net(points, mask, state, positions=positions, previous_messages=prev if L else None)
            for gi, pos in enumerate((POSITIONS[t], other_positions[t])):
                for i, nbrs in enumerate(_neighbours(pos, cfg.R)):
                    q, g, outgoing = _agent(net, layers, obs[gi][i], {j: prev[gi, j] for j in nbrs})
                    seen_neighbours.add(min(len(nbrs), 2))
                    np.testing.assert_allclose(q, batch.q_star[gi, i].numpy(), rtol=0, atol=1e-5)
                    if cfg.use_constraint:
                        np.testing.assert_allclose(g, batch.g[gi, i].numpy(), rtol=0, atol=1e-5)
                    else:
                        assert g is None
                    assert outgoing.shape == (L, G) and outgoing.dtype == np.float32
                    np.testing.assert_allclose(outgoing, batch.messages[gi, i].numpy(), rtol=0, atol=1e-5)
            prev = batch.messages
    assert seen_neighbours == {0, 1, 2}, "no neighbour, one and several must all have been flown"


def test_the_weights_are_the_models_own() -> None:
    net = _net(CONFIGS["paper"])
    layers = NumpyAgentLayers(net)
    first = layers.branches[0][0]
    assert np.shares_memory(first.graph_filter[0], net.traj_layers[0].graph_filter.weight.detach().numpy())
    with torch.no_grad():  # a change to the model's weights is what the numpy layers compute with
        net.traj_layers[0].graph_filter.weight.mul_(2.0)
    assert np.array_equal(first.graph_filter[0], net.traj_layers[0].graph_filter.weight.detach().numpy())
