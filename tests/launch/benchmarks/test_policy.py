"""The benchmarks run and report consistent numbers (not that the machine is fast: that is measured,
not asserted)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from agent.policy.config import default_config
from agent.policy.features import build_observation
from agent.policy.model import PolicyNet
from launch.benchmarks.policy import analytic_flops, bench_memory, bench_policy, network_flops


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    """One torch thread, as an agent runs (tests/agent/policy/conftest.py says why), then restored."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"gnn": False},
        {"use_constraint": False},
        {"self_through_codec": True},
        {"point_encoder": "pointnet_maxpool"},
    ],
)
def test_flop_count_matches_the_hand_count(changes: dict) -> None:
    cfg = default_config().replace(n_points=200, **changes)
    torch.manual_seed(0)
    model = PolicyNet(cfg).eval()
    rng = np.random.default_rng(0)
    obs = build_observation(rng.uniform(-4, 4, (150, 3)), [1, 0, 0], [0, 1, 0], [1, 0, 0, 0], [3, 3, 0], cfg)
    heard = {j: torch.randn(cfg.n_message_layers, cfg.G) for j in range(3)}
    counted, by_hand = network_flops(model, obs, heard), analytic_flops(cfg, 150, 3)
    assert counted == {k: v for k, v in by_hand.items() if k in counted}
    assert counted["total"] == by_hand["total"] > 0


def test_bench_policy_report() -> None:
    r = bench_policy(n_points=300, repeats=10)
    assert r["flops_per_plan"] == r["flops_analytic"]["total"]
    assert 0 < r["plan_ms"]["p50"] <= r["plan_ms"]["p99"]
    assert r["network_ms"]["p50"] < r["plan_ms"]["p50"]
    assert set(r["stages_ms"]) == {"features", "pointnet", "dmon", "maxpool", "gnn", "qp"}
    assert sum(r["qp_statuses"].values()) == 10
    assert r["network_gflops"] > 0 and r["fraction_of_sgemm"] > 0
    assert 0 < r["saliency_ms"]["pointbackprop_only"]["p50"]


@pytest.mark.slow
def test_bench_memory_reports_pss_by_stage() -> None:
    r = bench_memory(n_plans=5, n_points=300)
    stages = r["pss_mib_by_stage"]
    assert list(stages) == [
        "interpreter",
        "numpy",
        "runtime imported (torch)",
        "checkpoint loaded",
        "after plans",
    ]
    assert 0 < stages["interpreter"] < stages["runtime imported (torch)"] <= r["pss_mib"] * 1.05
    assert r["torch_modules_imported"] > 0 and r["top_mappings_mib"]
