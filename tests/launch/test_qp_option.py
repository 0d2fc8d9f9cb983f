"""--qp proxqp|daqp (the projection's solver, agent/projection_daqp.py) and --gnn-layers torch|numpy
(agent/policy/numpy_layers.py): refused when unknown by the agent, swarm.py and evaluate.py before
anything starts, passed to every agent, DAQP and numpy the learned planner's defaults in real time
only; and an agent process flying with DAQP end to end."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.__main__ import parse_args as agent_args
from agent.__main__ import planner_settings as agent_settings
from agent.planners import DroneConfig
from agent.planners import settings as planner_settings
from agent.planners.settings import REAL_TIME_GNN_LAYERS, REAL_TIME_QP, resolve
from agent.projection_daqp import DAQPProjector
from launch import evaluate, swarm
from launch.evaluation import missions
from tests.launch.test_swarm import CROSSING, processes_mentioning, run_swarm
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = str(ROOT / "scenarios" / "default.yaml")
DRONE = DroneConfig.from_scenario(load_scenario(DEFAULT))
LEARNED = ["--planner", "learned", "--checkpoint", "m.pt"]


def swarm_settings(argv: list[str], sim_time: bool):
    """What swarm.py resolves for these flags (main's own call, no process started)."""
    return planner_settings.settings_from_args(swarm.parse_args(argv), DRONE, sim_time)


def agent_resolves(flags: list[str], *clock: str):
    """What an agent process started with these planner flags flies."""
    args = agent_args(["--id", "0", "--scenario", DEFAULT, *flags, *clock])
    return agent_settings(args, load_scenario(DEFAULT))


def test_unknown_solvers_are_refused_before_anything_starts(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        agent_args(["--id", "0", "--scenario", DEFAULT, "--qp", "osqp"])
    assert exit_.value.code == 2 and "invalid choice: 'osqp'" in capsys.readouterr().err
    assert agent_resolves(["--planner", "direct"]).qp == "proxqp"
    out = tmp_path / "runs"
    with pytest.raises(SystemExit):
        swarm.main(["--out", str(out), "--quiet", "--qp", "osqp"])
    assert not out.exists()
    with pytest.raises(SystemExit):
        evaluate.main(["--scenario", DEFAULT, "--qp", "osqp"])
    # The study solves with ProxQP: refused, not silently ignored.
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(["--protocol", "quick", "--qp", "daqp"])
    assert exit_.value.code == 2 and "--qp" in capsys.readouterr().err


def test_daqp_is_the_learned_planners_default_in_real_time_only():
    assert swarm_settings(LEARNED, sim_time=False).qp == REAL_TIME_QP == "daqp"
    assert swarm_settings(LEARNED, sim_time=True).qp == "proxqp"
    assert swarm_settings(["--planner", "direct"], sim_time=False).qp == "proxqp"
    assert swarm_settings([*LEARNED, "--qp", "proxqp"], sim_time=False).qp == "proxqp"  # given: kept
    flags = swarm_settings(LEARNED, sim_time=False).to_argv()
    assert flags[flags.index("--qp") + 1] == "daqp"
    assert agent_resolves(flags, "--sim-time").qp == "daqp"
    # ProxQP is written out too: the agent, in real time, keeps it.
    flags = swarm_settings(LEARNED, sim_time=True).to_argv()
    assert flags[flags.index("--qp") + 1] == "proxqp" and agent_resolves(flags).qp == "proxqp"


def test_numpy_gnn_layers_are_the_learned_planners_default_in_real_time_only(capsys):
    assert swarm_settings(LEARNED, sim_time=False).gnn_layers == REAL_TIME_GNN_LAYERS == "numpy"
    assert swarm_settings(LEARNED, sim_time=True).gnn_layers == "torch"
    assert swarm_settings([*LEARNED, "--gnn-layers", "torch"], sim_time=False).gnn_layers == "torch"
    flags = swarm_settings(LEARNED, sim_time=False).to_argv()
    assert flags[flags.index("--gnn-layers") + 1] == "numpy"
    assert agent_resolves(flags, "--sim-time").gnn_layers == "numpy"
    flags = swarm_settings(LEARNED, sim_time=True).to_argv()
    assert flags[flags.index("--gnn-layers") + 1] == "torch" and agent_resolves(flags).gnn_layers == "torch"
    assert agent_resolves(LEARNED, "--sim-time").gnn_layers == "torch"
    assert agent_resolves(LEARNED).gnn_layers == "numpy"  # by hand in real time: real time's default
    with pytest.raises(SystemExit):
        agent_args(["--id", "0", "--scenario", DEFAULT, "--gnn-layers", "jax"])
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(["--protocol", "quick", "--gnn-layers", "numpy"])
    assert exit_.value.code == 2 and "--gnn-layers" in capsys.readouterr().err


def test_evaluate_builds_every_drones_projection_with_the_solver(monkeypatch):
    built = []
    real = planner_settings.make_planner

    def recorded(*args, **kwargs):
        planner = real(*args, **kwargs)
        built.append(type(planner.projector))
        return planner

    monkeypatch.setattr(planner_settings, "make_planner", recorded)
    daqp = resolve(DRONE, True, planner="direct", qp="daqp")
    report = missions.evaluate(DEFAULT, [1], daqp, timeout_s=0.3, quiet=True)
    assert report["qp"] == "daqp"
    assert len(built) >= 3 and set(built) == {DAQPProjector}


@pytest.mark.slow
def test_agents_fly_with_daqp_end_to_end(tmp_path):
    """The flag reaches the agent processes, which fly the crossing inside the corridor with it."""
    crossing = tmp_path / "crossing.yaml"
    crossing.write_text(CROSSING)
    proc, result = run_swarm(
        tmp_path,
        "--n", "4", "--planner", "direct", "--sim-time", "--scenario", str(crossing),
        "--corridor", "0.3", "--goal-source", "scan_guide", "--qp", "daqp",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert result["success"], result["agents"]
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_the_shipped_model_flies_with_the_real_time_inference_end_to_end(tmp_path):
    """Agent processes with DAQP's projection and numpy GNN layers (real time's defaults), in sim time
    so that the flight does not depend on the machine's load: the shipped model flies both pairs to
    their goals (the crossing drone's 26 m do not fit the file's 6 s), no collision, every tick
    answered."""
    from tests.launch.test_learned_swarm import TWO_PAIRS

    scenario = tmp_path / "two-pairs.yaml"
    scenario.write_text(TWO_PAIRS)
    proc, result = run_swarm(
        tmp_path,
        "--sim-time", "--planner", "learned", "--scenario", str(scenario),
        "--qp", "daqp", "--gnn-layers", "numpy",
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr + proc.stdout
    agents = result["agents"]
    assert all(a["reached"] for a in agents[:4]) and not any(a["collided"] for a in agents), agents
    assert all(a["answered"] == a["asked"] for a in result["answers"].values())
    assert "QP daqp, GNN layers numpy" in proc.stdout
    assert not processes_mentioning(str(tmp_path))
