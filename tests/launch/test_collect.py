"""launch/collect.py on a few ticks of the paper's training scene: the files, the labels (rebuilt
from the stored scans), determinism, resuming, and bad arguments."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agent.policy.dataset import load_mission
from agent.policy.safe_set import SafeSetLabeller, cloud_without_self, joint_cloud
from comms.trajectory import BSpline, control_points_from_q
from launch.collect import main

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["--seeds", "3", "--max-ticks", "4", "--random", "6"]


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    assert main([*ARGS, "--out", str(out)]) == 0
    return out


def test_files_and_manifest(collected, capsys):
    manifest = json.loads((collected / "manifest.json").read_text())
    (row,) = manifest["missions"]
    assert row["seed"] == 3 and row["file"] == "mission-3.npz" and not row["completed"]
    data = load_mission(collected / "mission-3.npz")
    assert len(data) == row["samples"] == manifest["samples"] == 4 * 8  # 4 ticks x 8 drones
    assert data.meta["scenario"] == "forest-d10-n8" and data.meta["random_per_sample"] == 6
    assert sum(len(data.scan(k)) for k in range(len(data))) > 0


def test_labels_start_at_the_state_and_match_definition_1(collected):
    data = load_mission(collected / "mission-3.npz")
    spline = BSpline(data.meta["horizon"])
    labeller = SafeSetLabeller(spline, margin_start=data.meta["margin_start"])
    for k in range(len(data)):
        expert = control_points_from_q(data.q[k])
        np.testing.assert_allclose(spline.evaluate(expert, 0.0)[0], 0.0, atol=1e-9)  # ego frame, from now
        np.testing.assert_allclose(spline.evaluate(expert, 0.0, 1)[0], data.velocity[k], atol=1e-6)
    # Rebuild each tick's joint cloud from the stored scans: the stored labels must follow.
    for tick in np.unique(data.tick):
        rows = np.flatnonzero(data.tick == tick)
        cloud = joint_cloud(data.position[rows], [data.scan(k) for k in rows])
        for k in rows:
            cps = data.random_q[k].astype(float).reshape(-1, 3, spline.n_control).transpose(0, 2, 1)
            np.testing.assert_allclose(cps[:, 0], 0.0, atol=1e-5)
            own = cloud_without_self(cloud, data.position[k], data.meta["radius"])
            safe = labeller.is_safe(data.position[k] + cps, own)
            # float32 storage moves a control point by < 1e-6 m: no hull here sits that near its margin
            np.testing.assert_array_equal(safe, data.random_safe[k])


def test_deterministic_and_resumable(collected, tmp_path, capsys):
    assert main([*ARGS, "--out", str(tmp_path)]) == 0
    a, b = load_mission(collected / "mission-3.npz"), load_mission(tmp_path / "mission-3.npz")
    # Equal up to ProxQP's last bits (they vary with heap alignment; commits are rounded to 1 um).
    for name, atol in (("q", 1e-9), ("random_q", 1e-6), ("position", 1e-9), ("points", 1e-5)):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol)
    np.testing.assert_array_equal(a.random_safe, b.random_safe)
    np.testing.assert_array_equal(a.point_offsets, b.point_offsets)
    capsys.readouterr()
    assert main([*ARGS, "--out", str(tmp_path)]) == 0  # the file is there: kept, not flown again
    assert "(kept)" in capsys.readouterr().out


def test_bad_arguments_fail_before_flying(tmp_path, capsys):
    assert main(["--seeds", "x-y", "--out", str(tmp_path)]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nname: x\n")
    assert main(["--scenario", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    assert main(["--guidance", "scan_memory", "--guide-narrow", "0.7", "--out", str(tmp_path)]) == 2
    assert "narrow_clearances_m" in capsys.readouterr().err
    assert not (tmp_path / "manifest.json").exists()


def test_the_scan_guided_expert_takes_the_narrow_ladder(tmp_path):
    out = tmp_path / "narrow"
    assert main([*ARGS, "--guidance", "scan_memory", "--guide-narrow", "0.3", "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["guidance"] == "scan_memory" and manifest["guide_narrow_m"] == [0.3]


def test_a_dagger_round_records_the_experts_labels_and_its_round(tmp_path, capsys):
    from agent.policy.checkpoint import save_checkpoint
    from agent.policy.config import default_config
    from agent.policy.model import PolicyNet

    learner = tmp_path / "learner.pt"
    save_checkpoint(learner, PolicyNet(default_config()))  # untrained: the expert will take over
    out = tmp_path / "r1"
    assert main([*ARGS, "--out", str(out), "--dagger", str(learner), "--takeover-margin", "0.3"]) == 0
    data = load_mission(out / "mission-3.npz")
    assert data.meta["round"] == 1 and data.meta["learner"] == "learner.pt"
    outcome = data.meta["outcome"]
    assert outcome["learner_ticks"] == len(data) == 32 and 0 <= outcome["takeovers"] <= 32
    assert "take-overs" in capsys.readouterr().out
    # The labels are the expert's fresh plans from each visited state: they start there.
    assert set(data.status) <= {"ok", "previous", "braking"}
    np.testing.assert_allclose(control_points_from_q(data.q[0])[0], 0.0, atol=1e-9)
    assert main([*ARGS, "--out", str(out), "--dagger", str(tmp_path / "absent.pt")]) == 2
