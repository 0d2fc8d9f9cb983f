"""LearnedPolicy: what the agent process runs per scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agent.policy.checkpoint import save_checkpoint
from agent.policy.config import default_config
from agent.policy.features import build_observation
from agent.policy.model import PolicyNet
from agent.policy.runtime import LearnedPolicy

CFG = default_config().replace(n_points=256)


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    return save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "policy.pt", PolicyNet(CFG), meta={"note": "test"}
    )


def _inputs(rng: np.random.Generator) -> dict:
    return {
        "scan_points": rng.uniform(-4, 4, size=(300, 3)),
        "velocity": rng.uniform(-3, 3, 3),
        "acceleration": rng.uniform(-5, 5, 3),
        "quaternion": [0.9, 0.1, 0.0, 0.2],
        "goal_rel": [10.0, -3.0, 1.0],
    }


def test_plan_equals_the_network(policy_path: Path) -> None:
    before = torch.get_num_threads()
    try:
        policy = LearnedPolicy(policy_path)
        assert torch.get_num_threads() == 1
        assert policy.meta == {"note": "test"} and policy.message_shape == (5, 5)
        rng = np.random.default_rng(0)
        args = _inputs(rng)
        msgs = {4: rng.normal(size=(5, 5)), 9: rng.normal(size=(5, 5)).astype(np.float32)}
        out = policy.plan(**args, neighbour_messages=msgs)
        assert out.q_star.shape == (30,) and out.q_star.dtype == np.float64
        assert out.g.shape == (30,) and out.outgoing.shape == (5, 5) and out.outgoing.dtype == np.float32
        assert out.n_truncated_points == 44 and out.n_rejected_messages == 0
        stages = {"cpu_guide", "cpu_features", "cpu_pointnet", "cpu_layers"}
        assert set(out.timings) == {"features", "network", "total", *stages} and out.timings["total"] > 0
        assert all(out.timings[stage] >= 0 for stage in stages)
        obs = build_observation(
            args["scan_points"],
            args["velocity"],
            args["acceleration"],
            args["quaternion"],
            args["goal_rel"],
            CFG,
        )
        with torch.inference_mode():
            ref = policy.model.forward_agent(
                obs, {k: torch.tensor(v, dtype=torch.float32) for k, v in msgs.items()}
            )
        # Bit for bit: the runtime feeds PointNet the present points without padding them first.
        np.testing.assert_array_equal(out.q_star, ref.q_star.numpy().astype(np.float64))
        np.testing.assert_array_equal(out.g, ref.g.numpy().astype(np.float64))
        np.testing.assert_array_equal(out.outgoing, ref.outgoing.numpy())
        # The network in numpy (agent/policy/numpy_layers.py): torch's numbers up to float rounding,
        # within the 1e-5 of the batched and distributed forms.
        fast = LearnedPolicy(policy_path, gnn_layers="numpy").plan(**args, neighbour_messages=msgs)
        np.testing.assert_allclose(fast.q_star, out.q_star, rtol=0, atol=1e-5)
        np.testing.assert_allclose(fast.g, out.g, rtol=0, atol=1e-5)
        np.testing.assert_allclose(fast.outgoing, out.outgoing, rtol=0, atol=1e-5)
        assert fast.outgoing.dtype == np.float32 and fast.q_star.dtype == np.float64
        with pytest.raises(ValueError, match="unknown GNN layers 'jax'; valid: torch, numpy"):
            LearnedPolicy(policy_path, gnn_layers="jax")
    finally:
        torch.set_num_threads(before)


def test_bad_messages_and_points_are_dropped_and_counted(policy_path: Path) -> None:
    before = torch.get_num_threads()
    try:
        policy = LearnedPolicy(policy_path)
        rng = np.random.default_rng(1)
        args = _inputs(rng)
        args["scan_points"][:7] = np.nan
        good = rng.normal(size=(5, 5))
        bad = {1: good, 2: np.zeros((4, 5)), 3: np.full((5, 5), np.inf), 5: "garbage"}
        out = policy.plan(**args, neighbour_messages=bad)
        assert out.n_dropped_points == 7 and out.n_rejected_messages == 3
        clean = policy.plan(**args, neighbour_messages={1: good})
        np.testing.assert_array_equal(out.q_star, clean.q_star)
    finally:
        torch.set_num_threads(before)


def test_ablations_send_fewer_layers() -> None:
    before = torch.get_num_threads()
    try:
        no_gnn = LearnedPolicy.from_model(PolicyNet(CFG.replace(gnn=False)))
        out = no_gnn.plan(**_inputs(np.random.default_rng(2)), neighbour_messages={1: np.zeros((5, 5))})
        assert out.outgoing.shape == (0, 5) and no_gnn.message_shape == (0, 5)
        no_opt = LearnedPolicy.from_model(PolicyNet(CFG.replace(use_constraint=False)))
        out = no_opt.plan(**_inputs(np.random.default_rng(3)))
        assert out.g is None and out.outgoing.shape == (3, 5)
    finally:
        torch.set_num_threads(before)
