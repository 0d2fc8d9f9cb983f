"""Training on a tiny collected data set: graphs built from missions, the split, a loss that falls
when a batch is fitted, and launch/train.py writing a checkpoint the learned planner accepts."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agent.planners import make_planner
from agent.planners.base import DroneConfig
from agent.planners.settings import PlannerSettings
from agent.policy.checkpoint import load_checkpoint, load_policy
from agent.policy.config import default_config
from agent.policy.dataset import load_mission
from agent.policy.model import PolicyNet
from agent.policy.training import (
    Graphs,
    TrainConfig,
    Trainer,
    graphs_from_missions,
    split_graphs,
    split_indices,
    turn_graphs,
)
from launch.collect import DEFAULT_SCENARIO
from launch.collect import main as collect_main
from launch.evaluation.missions import evaluate
from launch.train import attitude_of
from launch.train import main as train_main
from world.scenarios import load_scenario


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    for seed in ("1", "2", "3"):
        assert collect_main(["--seeds", seed, "--max-ticks", "3", "--random", "5", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def small_config():
    # A narrower network keeps the test fast; the data path is the same.
    return default_config().replace(n_points=256, pointnet_widths=(16, 32, 64), tnet_widths=(16, 32))


def test_graphs_group_a_tick_and_pad(data_dir, small_config):
    missions = [load_mission(p) for p in sorted(data_dir.glob("mission-*.npz"))]
    graphs = graphs_from_missions(missions, small_config)
    assert len(graphs) == 9  # 3 missions x 3 ticks
    assert graphs.points.shape == (9, 8, 256, 3) and graphs.random_q.shape == (9, 8, 5, 30)
    assert graphs.mission.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    # Split by mission (the default): each mission's ticks all land in one part.
    parts = split_graphs(graphs, TrainConfig(epochs=1))
    assert sorted(torch.cat(parts).tolist()) == list(range(9))
    missions_of = [{int(graphs.mission[i]) for i in part} for part in parts]
    assert all(len(m) == 1 for m in missions_of) and set().union(*missions_of) == {0, 1, 2}
    assert bool(graphs.agent_mask.all())  # nobody arrived in 3 ticks: no padding here
    first = missions[0]
    rows = np.flatnonzero(first.tick == first.tick.min())
    np.testing.assert_allclose(graphs.q_expert[0].numpy(), first.q[rows], atol=1e-6)
    train, val, test = split_indices(10, (0.6, 0.3, 0.1), seed=0)
    assert (len(train), len(val), len(test)) == (6, 3, 1)
    assert sorted(torch.cat([train, val, test]).tolist()) == list(range(10))
    assert [len(part) for part in split_indices(6, (0.6, 0.3, 0.1), seed=0)] == [4, 1, 1]
    assert [len(part) for part in split_indices(2, (0.6, 0.3, 0.1), seed=0)] == [2, 0, 0]


def test_fitting_one_batch_lowers_every_loss(data_dir, small_config):
    missions = [load_mission(p) for p in sorted(data_dir.glob("mission-*.npz"))]
    graphs = graphs_from_missions(missions, small_config)
    torch.manual_seed(0)
    trainer = Trainer(PolicyNet(small_config), TrainConfig(epochs=1, batch_graphs=2), attitude=attitude_of)
    batch = graphs.take(torch.arange(2))
    with torch.no_grad():
        before = {k: float(v) for k, v in trainer.losses(batch, use_qp=False).items()}
    for _ in range(40):
        terms = trainer.losses(batch, use_qp=False)
        trainer.optimiser.zero_grad()
        terms["total"].backward()
        trainer.optimiser.step()
    with torch.no_grad():
        after = trainer.losses(batch, use_qp=True)  # scored through the QP layer this time
    assert float(after["trajectory"]) < 0.5 * before["trajectory"]
    assert float(after["collision"]) < before["collision"]
    assert np.isfinite(float(after["dmon"]))


def test_train_script_writes_a_checkpoint_the_planner_accepts(data_dir, tmp_path, capsys):
    out = tmp_path / "model.pt"
    args = ["--data", str(data_dir), "--out", str(out), "--epochs", "2", "--qp-after", "1"]
    assert train_main([*args, "--eval-seeds", "4", "--eval-every", "2", "--eval-workers", "1"]) == 0
    history = json.loads(out.with_suffix(".history.json").read_text())
    assert [row["epoch"] for row in history] == [0, 1] and history[1]["qp"] and "test" in history[-1]
    # The closed-loop check flew the held-back seed once, at the last epoch, and selected on it.
    assert "closed_loop" not in history[0] and history[1]["closed_loop"]["missions"] == 1
    assert load_checkpoint(out).meta["selected_on"]["epoch"] == 1
    assert out.with_suffix(".losses.png").stat().st_size > 0
    assert "epoch 2/2 (QP)" in capsys.readouterr().out
    model = load_policy(out)
    assert model.config.R == 4.0 and model.config.v_max == (3.5, 3.5, 3.5)
    planner = make_planner(
        "learned", DroneConfig.from_scenario(load_scenario(DEFAULT_SCENARIO)), checkpoint=str(out)
    )
    assert planner.name == "learned"
    # ... and the in-process sweep flies it (one short mission).
    flown = PlannerSettings("learned", checkpoint=str(out))
    report = evaluate(str(DEFAULT_SCENARIO), [1], flown, timeout_s=0.5, quiet=True)
    assert report["planner"] == "learned" and report["seeds"][0]["plan_statuses"]
    with pytest.raises(FileNotFoundError):
        evaluate(
            str(DEFAULT_SCENARIO), [1], PlannerSettings("learned", checkpoint=str(tmp_path / "absent.pt"))
        )


@pytest.mark.parametrize("switch, field", [("--no-gnn", "gnn"), ("--no-constraint", "use_constraint")])
def test_the_ablation_switches_train_the_paper_s_ablations(data_dir, tmp_path, switch, field):
    out = tmp_path / "ablation.pt"
    args = [
        "--data",
        str(data_dir),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--qp-after",
        "1",
        "--eval-seeds",
        "",
    ]
    assert train_main([*args, switch]) == 0
    config = load_policy(out).config
    assert getattr(config, field) is False
    assert getattr(config, "use_constraint" if field == "gnn" else "gnn") is True
    report = evaluate(
        str(DEFAULT_SCENARIO), [1], PlannerSettings("learned", checkpoint=str(out)), timeout_s=0.3, quiet=True
    )
    assert report["seeds"][0]["plan_statuses"]


def test_train_script_refuses_an_empty_folder(tmp_path, capsys):
    assert train_main(["--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    assert "no mission-*.npz" in capsys.readouterr().err


def test_cutting_the_padding_changes_no_loss(data_dir):
    missions = [load_mission(p) for p in sorted(data_dir.glob("mission-*.npz"))]
    graphs = graphs_from_missions(missions, default_config())  # 1500 slots, scans of a few hundred
    torch.manual_seed(0)
    trainer = Trainer(PolicyNet(default_config()), TrainConfig(epochs=1), attitude=attitude_of)
    batch = graphs.take(torch.arange(3))
    assert batch.points.shape[2] < graphs.points.shape[2]  # the slots were cut
    full = Graphs(**{name: getattr(graphs, name)[:3] for name in graphs.__dataclass_fields__})
    with torch.no_grad():
        cut, whole = trainer.losses(batch, use_qp=False), trainer.losses(full, use_qp=False)
    for name in ("trajectory", "collision", "dmon"):
        torch.testing.assert_close(cut[name], whole[name], rtol=1e-5, atol=1e-6)


def test_quarter_turns_are_an_exact_symmetry_of_a_batch(data_dir, small_config):
    missions = [load_mission(p) for p in sorted(data_dir.glob("mission-*.npz"))]
    graphs = graphs_from_missions(missions, small_config)
    batch = graphs.take(torch.arange(3))
    limits = (np.asarray(small_config.v_max), np.asarray(small_config.a_max))
    once = turn_graphs(batch, torch.tensor([1, 2, 3]), limits, attitude_of)
    # The turned control points are the originals turned: q (axis-major) x -> -y... per graph.
    cp, cp_turned = batch.q_expert.reshape(3, -1, 3, 10), once.q_expert.reshape(3, -1, 3, 10)
    torch.testing.assert_close(cp_turned[0, :, 0], -cp[0, :, 1])  # +90 deg: x' = -y
    torch.testing.assert_close(cp_turned[1, :, :2], -cp[1, :, :2])  # 180 deg
    torch.testing.assert_close(cp_turned[..., 2, :], cp[..., 2, :])  # z never changes
    # Distances (what the Definition 1 labels are made of) are unchanged, labels carried as they are.
    ends = once.random_q.reshape(*once.random_q.shape[:3], 3, 10)[..., -1]
    ends0 = batch.random_q.reshape(*batch.random_q.shape[:3], 3, 10)[..., -1]
    pts, pts0 = once.points[:, :, :50], batch.points[:, :, :50]
    torch.testing.assert_close(torch.cdist(ends, pts), torch.cdist(ends0, pts0), rtol=1e-5, atol=1e-5)
    assert torch.equal(once.random_safe, batch.random_safe)
    # The attitude is what the world reports for the turned acceleration, not a turned quaternion.
    acc = once.state[..., 6:9] * torch.tensor(small_config.a_max)
    expected = attitude_of(acc.reshape(-1, 3).double().numpy()).reshape(once.state[..., 9:13].shape)
    np.testing.assert_allclose(once.state[..., 9:13].numpy(), expected, atol=1e-5)
    # Four quarter turns are the identity.
    back = batch
    for _ in range(4):
        back = turn_graphs(back, torch.tensor([1, 1, 1]), limits, attitude_of)
    for name in ("points", "state", "q_expert", "random_q", "velocity", "acceleration"):
        torch.testing.assert_close(getattr(back, name), getattr(batch, name), rtol=1e-5, atol=1e-5)


def test_turning_refuses_unequal_horizontal_limits(small_config):
    lopsided = small_config.replace(a_max=(20.0, 10.0, 9.6))
    with pytest.raises(ValueError, match="equal x and y limits"):
        Trainer(PolicyNet(lopsided), TrainConfig(epochs=1), attitude=attitude_of)
    with pytest.raises(ValueError, match="attitude"):
        Trainer(PolicyNet(small_config), TrainConfig(epochs=1))
