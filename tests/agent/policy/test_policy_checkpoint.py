"""Checkpoints: round trip, atomic writes, and clear errors for missing or bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agent.policy.checkpoint import CheckpointError, load_checkpoint, load_policy, save_checkpoint
from agent.policy.config import default_config
from agent.policy.features import build_observation
from agent.policy.model import PolicyNet

CFG = default_config().replace(n_points=64, use_constraint=False)


def _obs():
    rng = np.random.default_rng(0)
    return build_observation(rng.normal(size=(40, 3)), [1, 0, 0], [0, 0, 1], [1, 0, 0, 0], [3, 1, 0], CFG)


def test_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = PolicyNet(CFG)
    path = save_checkpoint(tmp_path / "p.pt", net, CFG, {"epoch": 7, "data": ["forest"]})
    ckpt = load_checkpoint(path)
    assert ckpt.config == CFG and ckpt.meta == {"epoch": 7, "data": ["forest"]}
    loaded = load_policy(path)
    assert not loaded.training
    msgs = {2: torch.randn(3, 5)}
    with torch.inference_mode():
        a, b = net.eval().forward_agent(_obs(), msgs), loaded.forward_agent(_obs(), msgs)
    torch.testing.assert_close(a.q_star, b.q_star, rtol=0, atol=0)
    assert [p.name for p in tmp_path.iterdir()] == ["p.pt"]  # no temporary left behind


def test_mapped_weights_are_the_files_pages_and_give_the_same_plan(tmp_path: Path) -> None:
    """mapped=True (what every agent loads): the same outputs bit for bit, and the weights are the
    file's own pages (a mapping of the checkpoint in /proc/self/maps), not a copy."""
    torch.manual_seed(1)
    net = PolicyNet(CFG)
    path = save_checkpoint(tmp_path / "mapped.pt", net, CFG)
    copied, mapped = load_checkpoint(path).model, load_checkpoint(path, mapped=True).model
    msgs = {2: torch.randn(3, 5)}
    with torch.inference_mode():
        a, b = copied.forward_agent(_obs(), msgs), mapped.forward_agent(_obs(), msgs)
    torch.testing.assert_close(a.q_star, b.q_star, rtol=0, atol=0)
    torch.testing.assert_close(a.outgoing, b.outgoing, rtol=0, atol=0)
    maps = Path("/proc/self/maps")
    if maps.exists():
        spans = []
        for line in maps.read_text().splitlines():
            fields = line.split()
            if len(fields) >= 6 and fields[5] == str(path.resolve()):
                lo, hi = (int(x, 16) for x in fields[0].split("-"))
                spans.append((lo, hi))
        assert spans, "the checkpoint is not mapped"
        weight = mapped.traj_layers[0].graph_filter.weight
        address = weight.untyped_storage().data_ptr()
        assert any(lo <= address < hi for lo, hi in spans), "the weights were copied out of the mapping"


def test_overwrite_is_atomic_replace(tmp_path: Path) -> None:
    path = tmp_path / "p.pt"
    save_checkpoint(path, PolicyNet(CFG), meta={"v": 1})
    save_checkpoint(path, PolicyNet(CFG), meta={"v": 2})
    assert load_checkpoint(path).meta == {"v": 2}
    assert len(list(tmp_path.iterdir())) == 1


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_policy(tmp_path / "nope.pt")


def test_corrupt_files_name_the_path(tmp_path: Path) -> None:
    good = save_checkpoint(tmp_path / "good.pt", PolicyNet(CFG))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:2000])
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    for bad in (truncated, junk):
        with pytest.raises(CheckpointError, match=bad.name):
            load_policy(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a pcswarm-policy checkpoint"):
        load_policy(foreign)


def test_config_and_weights_must_agree(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "p.pt", PolicyNet(CFG))
    payload = torch.load(path, weights_only=True)
    payload["config"]["n_clusters"] = 40  # the stored weights are for 51 clusters
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="mismatch.pt.*do not match"):
        load_policy(tmp_path / "mismatch.pt")
    payload["config"]["point_encoder"] = "voxels"
    torch.save(payload, tmp_path / "badconfig.pt")
    with pytest.raises(CheckpointError, match="badconfig.pt.*point_encoder"):
        load_policy(tmp_path / "badconfig.pt")


def test_save_rejects_bad_meta_and_mismatched_config(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="JSON-like"):
        save_checkpoint(tmp_path / "p.pt", PolicyNet(CFG), meta={"array": np.zeros(3)})
    with pytest.raises(ValueError, match="differs"):
        save_checkpoint(tmp_path / "p.pt", PolicyNet(CFG), CFG.replace(G=4))
    assert list(tmp_path.iterdir()) == []


def test_the_drone_a_checkpoint_was_trained_for_is_compared_to_float_tolerance() -> None:
    from agent.planners.base import DroneConfig
    from agent.policy.checkpoint import drone_mismatch
    from agent.projection import Limits

    def drone(v_max=(3.5, 3.5, 3.5), horizon=1.0, sensing_range=None) -> DroneConfig:
        return DroneConfig(
            Limits(v_max, CFG.a_max), horizon, CFG.R if sensing_range is None else sensing_range, 0.15
        )

    assert drone_mismatch(CFG, drone()) == []
    assert drone_mismatch(CFG, drone(v_max=(3.5 + 1e-12, 3.5, 3.5))) == []  # a YAML round trip's noise
    off = drone_mismatch(CFG, drone(v_max=(1.0, 1.0, 1.0), sensing_range=CFG.R + 1.0))
    assert (
        len(off) == 2
        and off[0].startswith("v_max: checkpoint (3.5, 3.5, 3.5)")
        and "sensing range R" in off[1]
    )
