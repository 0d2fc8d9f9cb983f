"""swarm.py's default planner: the shipped model where it was trained for the scenario's drone, the
`direct` test planner elsewhere, and always saying which."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agent.policy.checkpoint import save_checkpoint
from agent.policy.config import crazyflie_config, default_config
from agent.policy.model import PolicyNet
from launch import swarm
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]


SMALL = {"n_points": 64, "pointnet_widths": (8, 16, 32), "tnet_widths": (8, 16)}


@pytest.fixture()
def shipped(tmp_path, monkeypatch):
    """Two shipped-model paths under a temporary root, the kinematic one first (as swarm.py lists them)."""
    paths = (tmp_path / "models" / "kinematic.pt", tmp_path / "models" / "crazyflie.pt")
    monkeypatch.setattr(swarm, "SHIPPED_MODELS", paths)
    monkeypatch.setattr(swarm, "ROOT", tmp_path)
    return paths


def test_no_shipped_model_means_the_direct_default(shipped):
    path, reason = swarm.shipped_model_for(load_scenario(ROOT / "scenarios" / "default.yaml"))
    assert path is None and "no trained model ships yet" in reason


def test_each_scene_gets_the_shipped_model_of_its_limits(shipped):
    kinematic, crazyflie = shipped
    default = load_scenario(ROOT / "scenarios" / "default.yaml")
    cf_scene = load_scenario(ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml")
    save_checkpoint(kinematic, PolicyNet(default_config().replace(**SMALL)))
    assert swarm.shipped_model_for(default) == (kinematic, None)
    path, reason = swarm.shipped_model_for(cf_scene)  # only the kinematic model ships so far
    assert path is None and "models/kinematic.pt" in reason and "v_max" in reason and "horizon" in reason
    save_checkpoint(crazyflie, PolicyNet(crazyflie_config().replace(**SMALL)))
    assert swarm.shipped_model_for(cf_scene) == (crazyflie, None)
    assert swarm.shipped_model_for(default) == (kinematic, None)


def test_the_corridor_defaults_on_for_the_learned_planner_only_sized_to_the_drone():
    kinematic = load_scenario(ROOT / "scenarios" / "default.yaml").limits.radius
    crazyflie = load_scenario(ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml").limits.radius
    # The corridors the kinematic and the Crazyflie models were measured in.
    assert swarm.corridor_clearance(None, "learned", kinematic) == 0.3
    assert swarm.corridor_clearance(None, "learned", crazyflie) == 0.2
    assert swarm.corridor_clearance(None, "direct", kinematic) is None
    assert swarm.corridor_clearance("off", "learned", kinematic) is None
    assert swarm.corridor_clearance("0.4", "direct", kinematic) == 0.4
    for bad, match in (("-1", "positive"), ("wide", "metres or 'off'")):
        with pytest.raises(ValueError, match=match):
            swarm.corridor_clearance(bad, "learned", kinematic)
    with pytest.raises(ValueError, match="not 'expert'"):
        swarm.corridor_clearance("0.3", "expert", kinematic)


def fly_two_drones_for_a_second(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    """`swarm.py` with no --planner, 2 drones, 1 s of sim time, into tmp_path/runs; must exit 0."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "launch" / "swarm.py"), "--n", "2", "--sim-time", "--timeout", "1",
         *extra, "--out", str(tmp_path / "runs"), "--quiet"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    return done


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "models" / "forest-d10-n8.pt").is_file(), reason="no model ships")
def test_the_default_run_flies_the_shipped_model(tmp_path):
    """`swarm.py` with no --planner (what `make run` does) flies the learned planner on the shipped
    model, inside its corridor, and says so."""
    done = fly_two_drones_for_a_second(tmp_path)
    assert "planner 'learned', model models/forest-d10-n8.pt, scan corridor 0.3 m, share 0.5" in done.stdout
    (result,) = (tmp_path / "runs").glob("*/result.json")
    agents = json.loads(result.read_text())["measurements"]["agents"]
    assert {stats["planner"] for stats in agents.values()} == {"learned"}


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "models" / "forest-d10-n8-crazyflie.pt").is_file(), reason="no model ships")
def test_a_crazyflie_scene_flies_the_crazyflie_model(tmp_path):
    """On a Crazyflie scene the default is the model trained for the Crazyflie's limits (Crazyflie
    physics, the learned planner in every agent process)."""
    done = fly_two_drones_for_a_second(
        tmp_path, "--scenario", str(ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml")
    )
    assert "planner 'learned', model models/forest-d10-n8-crazyflie.pt, scan corridor 0.2 m" in done.stdout
    (result,) = (tmp_path / "runs").glob("*/result.json")
    doc = json.loads(result.read_text())
    assert {stats["planner"] for stats in doc["measurements"]["agents"].values()} == {"learned"}
    assert all("tracking_rms_m" in agent for agent in doc["agents"])  # flown by Crazyflie physics
