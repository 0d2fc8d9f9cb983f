"""agent/planners/settings.py: one planner's settings resolved by one set of rules for every front end.
The defaults by clock, drone and planner; a given flag wins; bad values are refused by flag name; the
agent's flags give the settings back exactly; swarm.py and evaluate.py resolve alike in sim time."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent import __main__ as agent_main
from agent.corridor import CorridorConfig
from agent.planners import DroneConfig
from agent.planners.settings import PlannerSettings, resolve, settings_from_args, settings_from_argv
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
KINEMATIC = ROOT / "scenarios" / "default.yaml"
CRAZYFLIE = ROOT / "scenarios" / "forest-d10-n8-crazyflie.yaml"
MODELS = {
    KINEMATIC: ROOT / "models" / "forest-d10-n8.pt",
    CRAZYFLIE: ROOT / "models" / "forest-d10-n8-crazyflie.pt",
}
shipped = pytest.mark.skipif(not all(p.is_file() for p in MODELS.values()), reason="no model ships")


def drone(scene: Path) -> DroneConfig:
    return DroneConfig.from_scenario(load_scenario(scene))


def summary(settings: PlannerSettings) -> tuple:
    corridor = settings.corridor
    return (
        settings.planner,
        None if settings.checkpoint is None else Path(settings.checkpoint).name,
        None if corridor is None else (corridor.clearance_m, corridor.share),
        settings.guide_every,
        settings.qp,
        settings.gnn_layers,
    )


@shipped
@pytest.mark.parametrize(
    ("scene", "sim_time", "planner", "expected"),
    [
        # No --planner: the shipped model of the scene's drone, in its corridor of two drone radii.
        (KINEMATIC, True, None, ("learned", "forest-d10-n8.pt", (0.3, 0.5), 1, "proxqp", "torch")),
        (KINEMATIC, False, None, ("learned", "forest-d10-n8.pt", (0.3, 0.5), 2, "daqp", "numpy")),
        (CRAZYFLIE, True, None, ("learned", "forest-d10-n8-crazyflie.pt", (0.2, 0.5), 1, "proxqp", "torch")),
        (CRAZYFLIE, False, None, ("learned", "forest-d10-n8-crazyflie.pt", (0.2, 0.5), 2, "daqp", "numpy")),
        (
            CRAZYFLIE,
            False,
            "learned",
            ("learned", "forest-d10-n8-crazyflie.pt", (0.2, 0.5), 2, "daqp", "numpy"),
        ),
        # The real-time inference is the learned planner's alone; direct and the expert fly no corridor.
        (KINEMATIC, True, "direct", ("direct", None, None, 1, "proxqp", "torch")),
        (KINEMATIC, False, "direct", ("direct", None, None, 1, "proxqp", "torch")),
        (CRAZYFLIE, False, "direct", ("direct", None, None, 1, "proxqp", "torch")),
        (KINEMATIC, True, "expert", ("expert", None, None, 1, "proxqp", "torch")),
        (CRAZYFLIE, False, "expert", ("expert", None, None, 1, "proxqp", "torch")),
    ],
)
def test_the_defaults_by_clock_drone_and_planner(scene, sim_time, planner, expected):
    settings = resolve(drone(scene), sim_time, planner=planner)
    assert summary(settings) == expected
    assert settings.checkpoint in (None, str(MODELS[scene]))
    assert (settings.goal_source, settings.budget_s, settings.guidance) == (None, None, "global")
    assert (settings.narrow_passages, settings.constraint_row) == (False, True)


def test_a_given_flag_wins_over_every_default():
    kinematic = drone(KINEMATIC)
    given = resolve(
        kinematic,
        sim_time=False,
        planner="learned",
        checkpoint="elsewhere.pt",
        corridor="0.4",
        corridor_share=1.0,
        guide_every=1,
        qp="proxqp",
        gnn_layers="torch",
    )
    assert summary(given) == ("learned", "elsewhere.pt", (0.4, 1.0), 1, "proxqp", "torch")
    assert resolve(kinematic, True, planner="learned", checkpoint="m.pt", corridor="OFF").corridor is None
    in_sim = resolve(kinematic, True, planner="learned", checkpoint="m.pt", guide_every=2, qp="daqp")
    assert (in_sim.guide_every, in_sim.qp) == (2, "daqp")
    direct = resolve(kinematic, False, planner="direct", corridor=0.25, goal_source="scan_memory")
    assert (direct.corridor, direct.goal_source) == (CorridorConfig(0.25, share=0.5), "scan_memory")
    assert (
        resolve(kinematic, True, planner="expert", guidance="sensed").expert_config.guidance_scope == "sensed"
    )


@pytest.mark.parametrize(
    ("given", "flag"),
    [
        ({"planner": "magic"}, "--planner"),
        ({"planner": "direct", "guide_every": 0}, "--guide-every"),
        ({"planner": "expert", "budget_s": 0.0}, "--budget-s"),
        ({"planner": "expert", "budget_s": math.nan}, "--budget-s"),
        ({"planner": "direct", "corridor": "wide"}, "--corridor"),
        ({"planner": "direct", "corridor": "-0.3"}, "--corridor"),
        ({"planner": "direct", "corridor": "0.3", "corridor_share": 1.5}, "--corridor-share"),
        ({"planner": "expert", "corridor": "0.3"}, "--corridor"),
        ({"planner": "direct", "goal_source": "teleport"}, "--goal-source"),
        ({"planner": "direct", "qp": "osqp"}, "--qp"),
        ({"planner": "learned", "checkpoint": "m.pt", "gnn_layers": "jax"}, "--gnn-layers"),
        ({"planner": "expert", "guidance": "psychic"}, "--guidance"),
    ],
)
def test_bad_values_are_refused_naming_the_flag(given, flag):
    with pytest.raises(ValueError, match=flag):
        resolve(drone(KINEMATIC), sim_time=True, **given)


def test_the_learned_planner_needs_a_model_and_an_agent_cannot_fly_in_process_planners():
    with pytest.raises(ValueError, match="--checkpoint"):
        PlannerSettings("learned")
    with pytest.raises(ValueError, match="in process only"):
        PlannerSettings("expert-projected").to_argv()
    tuned = PlannerSettings("direct", corridor=CorridorConfig(0.3, max_planes=8))
    with pytest.raises(ValueError, match="clearance and share only"):
        tuned.to_argv()


ROUND_TRIPS = [
    PlannerSettings("learned", checkpoint="m.pt", corridor=CorridorConfig(0.3, share=0.5), guide_every=2,
                    qp="daqp", gnn_layers="numpy"),
    PlannerSettings("learned", checkpoint="m.pt", goal_source="scan_memory", narrow_passages=True,
                    constraint_row=False),
    PlannerSettings("direct", corridor=CorridorConfig(0.25, share=0.7), goal_source="scan_guide",
                    guide_every=3, qp="daqp"),
    PlannerSettings("direct"),
    PlannerSettings("expert", budget_s=0.35, guidance="sensed"),
    PlannerSettings("expert"),
]  # fmt: skip


@pytest.mark.parametrize("settings", ROUND_TRIPS, ids=lambda s: " ".join(s.to_argv()))
@pytest.mark.parametrize("clock", [[], ["--sim-time"]], ids=["real time", "sim time"])
def test_the_agent_flags_give_the_settings_back_exactly(settings, clock):
    argv = ["--id", "3", "--scenario", str(CRAZYFLIE), *settings.to_argv(), *clock]
    args = agent_main.parse_args(argv)
    assert agent_main.planner_settings(args, load_scenario(CRAZYFLIE)) == settings
    assert settings_from_argv(settings.to_argv(), drone(KINEMATIC), sim_time=not clock) == settings


@shipped
@pytest.mark.parametrize("scene", [KINEMATIC, CRAZYFLIE])
def test_every_default_is_written_out_for_the_agent(scene):
    """A launcher's resolved settings, passed on, are what the agent flies in either clock (the agent
    resolves nothing of its own): the real-time defaults survive an agent started in sim time."""
    for sim_time in (True, False):
        settings = resolve(drone(scene), sim_time)
        assert settings_from_argv(settings.to_argv(), drone(scene), sim_time=not sim_time) == settings


def test_sim_time_builds_cold_projections_and_real_time_warm_ones():
    kinematic = drone(KINEMATIC)
    direct = PlannerSettings("direct", goal_source="scan_guide", guide_every=3)
    assert direct.build(kinematic, 7, sim_time=True).projector.warm_start is False
    real = direct.build(kinematic, 7, sim_time=False)
    assert real.projector.warm_start is True
    assert (real.guide.config.route_every, real.guide.config.route_phase) == (3, 1)  # phase: id % K
    expert = PlannerSettings("expert", budget_s=0.35, guidance="sensed").build(kinematic, 2, sim_time=True)
    assert (expert.agent_id, expert.budget_s, expert.expert.config.guidance_scope) == (2, 0.35, "sensed")
    projected = PlannerSettings("expert-projected", budget_s=0.35).build(kinematic, 1, sim_time=True)
    assert projected.name == "expert-projected" and projected.expert.budget_s is None


def test_the_launchers_line():
    model = str(ROOT / "models" / "forest-d10-n8.pt")
    learned = PlannerSettings(
        "learned", checkpoint=model, corridor=CorridorConfig(0.3, share=0.5), guide_every=2
    )
    assert learned.describe() == (
        "planner 'learned', model models/forest-d10-n8.pt, scan corridor 0.3 m, share 0.5,"
        " scan guide's route every 2 ticks, QP proxqp, GNN layers torch"
    )
    guided = PlannerSettings("direct", goal_source="scan_memory")
    assert guided.describe() == (
        "planner 'direct' along the scan guide (scan_memory; geometric, not the paper's), scan corridor off"
    )
    assert "avoids nothing" in PlannerSettings("direct").describe()
    assert "budget per replan 0.35 s" in PlannerSettings("expert", budget_s=0.35).describe()


SAME_FLAGS = [
    [],
    ["--planner", "learned", "--corridor", "off", "--guide-every", "2"],
    ["--planner", "direct", "--goal-source", "scan_memory", "--corridor", "0.3", "--corridor-share", "0.5"],
    ["--planner", "direct", "--corridor", "0.3", "--narrow-passages", "--qp", "daqp"],
    ["--planner", "expert", "--budget-s", "0.35", "--guidance", "sensed"],
]


@shipped
@pytest.mark.parametrize("flags", SAME_FLAGS, ids=lambda f: " ".join(f) or "no flags")
def test_swarm_and_evaluate_resolve_the_same_settings_in_sim_time(flags, monkeypatch, tmp_path, capsys):
    """What each front end's main() resolves from the same command line (stopped before anything
    flies): swarm.py --sim-time and evaluate.py, which flies in process in sim time."""
    from launch import evaluate, swarm
    from launch.run import config as run_config
    from launch.run import run as run_module

    resolved: dict[str, PlannerSettings] = {}

    class Stop(Exception):
        pass

    def recorder(name, module):
        def record(*args, **kwargs):
            resolved[name] = settings_from_args(*args, **kwargs)
            return resolved[name]

        monkeypatch.setattr(module, "settings_from_args", record)

    def stop(*args, **kwargs):
        raise Stop

    recorder("swarm", run_config)  # swarm.py's flags are resolved by launch/run/config.py
    recorder("evaluate", evaluate)
    monkeypatch.setattr(run_module, "run_dir_for", stop)  # after the planner: no router, no process
    monkeypatch.setattr(evaluate, "evaluate", stop)
    scene = ["--scenario", str(KINEMATIC)]
    with pytest.raises(Stop):
        swarm.main([*scene, "--sim-time", "--out", str(tmp_path), *flags])
    with pytest.raises(Stop):
        evaluate.main([*scene, "--seeds", "0", *flags])
    assert resolved["swarm"] == resolved["evaluate"]
    assert f"swarm: {resolved['swarm'].describe()}" in capsys.readouterr().out
