"""agent/policy/numpy_layers.py, the run-time network in numpy. NumpyAgentLayers (what an agent runs
after PointNet, decoder folded into the graph filter): the batched torch form's numbers within 1e-5
under unit-delay messaging, for the paper's network and every ablation, with no neighbour, one, and
several; it reads the model's own graph-filter weights (no copy). NumpyPointNet: torch's point summary
within 1e-5 for 0 to 1500 points. On the shipped checkpoint, LearnedPolicy's numpy plan is its torch
plan within 1e-5 (q*, g, the messages)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agent.policy.features import stack_observations
from agent.policy.numpy_layers import NumpyAgentLayers, NumpyPointNet, limit_blas_threads
from agent.policy.runtime import LearnedPolicy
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
    weight = net.traj_layers[0].graph_filter.weight.detach().numpy()
    # The own term's H_0 is a view of the graph filter; only the folded aggregate term is a copy.
    assert np.shares_memory(first.self_weight, weight)
    assert first.aggregate_weight.shape == (512, net.config.codec_hidden)
    assert np.array_equal(first.self_weight, weight[:, : net.config.traj_input_dim])
    encoder = NumpyPointNet(net)
    assert np.shares_memory(encoder.convs[-1][0], net.point_encoder.convs[-1].weight.detach().numpy())


@pytest.mark.parametrize("name", ["paper", "no_dmon", "residual_maxpool"])
def test_numpy_pointnet_equals_the_torch_summary(name: str) -> None:
    cfg = CONFIGS[name].replace(n_points=1500)
    net = _net(cfg)
    encoder = NumpyPointNet(net)
    rng = np.random.default_rng(2)
    for n_points in (0, 1, 5, 300, 1500):
        points = rng.uniform(-1.0, 1.0, size=(n_points, 3)).astype(np.float32)
        with torch.inference_mode():
            ref = net.summarise_points(torch.from_numpy(points), None)
        traj, pooled = encoder(points)
        assert traj.dtype == pooled.dtype == np.float32
        np.testing.assert_allclose(traj, ref.traj.numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(pooled, ref.pooled.numpy(), rtol=0, atol=1e-5)


def test_pointnet2_has_no_numpy_form() -> None:
    with pytest.raises(ValueError, match="no numpy form of PointNet2"):
        NumpyPointNet(_net(CONFIGS["pointnet2"]))


MODELS = Path(__file__).resolve().parents[3] / "models"
# The shipped model (max-pool), its DMoN and PointNet++ ablations (the latter: numpy GNN layers only).
SHIPPED = ["forest-d10-n8.pt", "forest-d10-n8-with_dmon.pt", "forest-d10-n8-pointnetpp.pt"]


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_models_numpy_plan_is_its_torch_plan_within_1e_5(name: str) -> None:
    path = MODELS / name
    if not path.is_file():
        pytest.skip(f"{name} is not in this checkout")
    reference = LearnedPolicy(path, gnn_layers="torch")
    fast = LearnedPolicy(path, gnn_layers="numpy")
    assert fast._numpy_layers is not None
    assert (fast._numpy_pointnet is None) == ("pointnetpp" in name)
    L, G = reference.message_shape
    rng = np.random.default_rng(3)
    for i in range(48):
        n_points = (0, 1, 7, 400, 900, 1600)[i % 6]
        args = (
            rng.normal(size=(n_points, 3)) * 3.0,
            rng.uniform(-3, 3, 3),
            rng.uniform(-9, 9, 3),
            rng.normal(size=4),
            rng.uniform(-20, 20, 3) * (i % 3) / 2,  # at, near and far from the goal
        )
        messages = {j: rng.normal(size=(L, G)) for j in range(i % 4)}
        ref, out = reference.plan(*args, messages), fast.plan(*args, messages)
        np.testing.assert_allclose(out.q_star, ref.q_star, rtol=0, atol=1e-5)
        np.testing.assert_allclose(out.g, ref.g, rtol=0, atol=1e-5)
        np.testing.assert_allclose(out.outgoing, ref.outgoing, rtol=0, atol=1e-5)
        assert out.n_truncated_points == ref.n_truncated_points


def test_numpy_blas_is_held_to_the_agents_thread() -> None:
    with open("/proc/self/maps") as maps:
        has_openblas = any("openblas" in line.lower() for line in maps)
    assert limit_blas_threads(1) is has_openblas
