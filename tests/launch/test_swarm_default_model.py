"""swarm.py's default planner (agent/planners/settings.py, agent/planners/shipped.py): the shipped model
where it was trained for the scenario's drone, the `direct` test planner elsewhere, and always saying
which."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agent.planners import DroneConfig
from agent.planners import shipped as shipped_models
from agent.planners.settings import resolve
from agent.policy.checkpoint import save_checkpoint
from agent.policy.config import crazyflie_config, default_config
from agent.policy.model import PolicyNet
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]


SMALL = {"n_points": 64, "pointnet_widths": (8, 16, 32), "tnet_widths": (8, 16)}


@pytest.fixture()
def shipped(tmp_path, monkeypatch):
    """Two shipped-model paths under a temporary root, the kinematic one first (as
    agent/planners/shipped.py lists them)."""
    paths = (tmp_path / "models" / "kinematic.pt", tmp_path / "models" / "crazyflie.pt")
    monkeypatch.setattr(shipped_models, "SHIPPED_MODELS", paths)
    monkeypatch.setattr(shipped_models, "ROOT", tmp_path)
    return paths


def drone(name: str) -> DroneConfig:
    return DroneConfig.from_scenario(load_scenario(ROOT / "scenarios" / name))


def test_no_shipped_model_means_the_direct_default(shipped):
    path, reason = shipped_models.shipped_model_for(drone("default.yaml"))
    assert path is None and "no trained model ships yet" in reason
    notes = []
    settings = resolve(drone("default.yaml"), sim_time=True, say=notes.append)
    assert settings.planner == "direct" and settings.corridor is None
    assert notes == [f"not flying the learned planner by default: {reason}"]
    with pytest.raises(ValueError, match="--planner learned needs --checkpoint PATH: no trained model ships"):
        resolve(drone("default.yaml"), sim_time=True, planner="learned")


def test_each_scene_gets_the_shipped_model_of_its_limits(shipped):
    kinematic, crazyflie = shipped
    default, cf_scene = drone("default.yaml"), drone("forest-d10-n8-crazyflie.yaml")
    save_checkpoint(kinematic, PolicyNet(default_config().replace(**SMALL)))
    assert shipped_models.shipped_model_for(default) == (kinematic, None)
    path, reason = shipped_models.shipped_model_for(cf_scene)  # only the kinematic model ships so far
    assert path is None and "models/kinematic.pt" in reason and "v_max" in reason and "horizon" in reason
    save_checkpoint(crazyflie, PolicyNet(crazyflie_config().replace(**SMALL)))
    assert shipped_models.shipped_model_for(cf_scene) == (crazyflie, None)
    assert shipped_models.shipped_model_for(default) == (kinematic, None)
    chosen = resolve(cf_scene, sim_time=False)
    assert (chosen.planner, chosen.checkpoint) == ("learned", str(crazyflie))


def test_the_corridor_defaults_on_for_the_learned_planner_only_sized_to_the_drone():
    kinematic, crazyflie = drone("default.yaml"), drone("forest-d10-n8-crazyflie.yaml")

    def clearance(flown: DroneConfig, planner: str, corridor: str | None = None) -> float | None:
        settings = resolve(flown, sim_time=True, planner=planner, checkpoint="m.pt", corridor=corridor)
        return None if settings.corridor is None else settings.corridor.clearance_m

    # The corridors the kinematic and the Crazyflie models were measured in.
    assert clearance(kinematic, "learned") == 0.3
    assert clearance(crazyflie, "learned") == 0.2
    assert clearance(kinematic, "direct") is None
    assert clearance(kinematic, "learned", "off") is None
    assert clearance(kinematic, "direct", "0.4") == 0.4
    for bad, match in (("-1", "positive"), ("wide", "metres or 'off'")):
        with pytest.raises(ValueError, match=match):
            clearance(kinematic, "learned", bad)
    with pytest.raises(ValueError, match="not 'expert'"):
        clearance(kinematic, "expert", "0.3")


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
