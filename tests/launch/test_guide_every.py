"""--guide-every K (the scan guide's route searched on one tick in K): refused below 1 by the agent,
swarm.py and evaluate.py before anything starts, and passed to every agent as --goal-source is. In
process: no flight."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.__main__ import main as agent_main
from agent.__main__ import parse_args as agent_args
from agent.__main__ import planner_settings as agent_settings
from agent.planners import DroneConfig
from agent.planners import settings as planner_settings
from agent.planners.settings import REAL_TIME_GUIDE_EVERY, resolve
from launch import evaluate, swarm
from launch.evaluation import missions
from tests.launch.test_swarm import CROSSING, processes_mentioning, run_swarm
from world.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = str(ROOT / "scenarios" / "default.yaml")
DRONE = DroneConfig.from_scenario(load_scenario(DEFAULT))


def test_the_agent_refuses_a_rate_below_one(capsys):
    argv = ["--id", "3", "--scenario", DEFAULT, "--planner", "direct"]
    assert agent_main([*argv, "--guide-every", "0"]) == 2
    assert "--guide-every must be >= 1" in capsys.readouterr().err
    assert agent_settings(agent_args(argv), load_scenario(DEFAULT)).guide_every == 1


def test_swarm_refuses_a_rate_below_one_before_any_process_starts(tmp_path, capsys):
    out = tmp_path / "runs"
    code = swarm.main(["--out", str(out), "--quiet", "--planner", "direct", "--guide-every", "0"])
    assert code == 2 and "--guide-every must be >= 1" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_agents_fly_the_scan_guide_at_a_lower_rate_end_to_end(tmp_path):
    """The flag reaches the agent processes (an agent refusing it would fail the run)."""
    crossing = tmp_path / "crossing.yaml"
    crossing.write_text(CROSSING)
    proc, result = run_swarm(
        tmp_path,
        "--n", "4", "--planner", "direct", "--sim-time", "--scenario", str(crossing),
        "--corridor", "0.3", "--goal-source", "scan_guide", "--guide-every", "3",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert result["success"], result["agents"]
    assert not processes_mentioning(str(tmp_path))


def test_swarm_passes_the_rate_to_every_agent_as_it_passes_the_goal_source():
    argv = ["--planner", "direct", "--goal-source", "scan_guide", "--guide-every", "3"]
    flags = swarm_settings(argv, sim_time=True).to_argv()
    assert flags[flags.index("--guide-every") + 1] == "3"
    assert flags[flags.index("--goal-source") + 1] == "scan_guide"
    # The default is written out too: an agent resolves nothing of its own.
    default = swarm_settings(["--planner", "direct"], sim_time=False).to_argv()
    assert default[default.index("--guide-every") + 1] == "1"
    # What the agent makes of it, in real time as in sim time.
    for clock in ([], ["--sim-time"]):
        parsed = agent_args(["--id", "0", "--scenario", DEFAULT, *flags, *clock])
        assert agent_settings(parsed, load_scenario(DEFAULT)).guide_every == 3


def swarm_settings(argv: list[str], sim_time: bool):
    """What swarm.py resolves for these flags (main's own call, no process started)."""
    return planner_settings.settings_from_args(swarm.parse_args(argv), DRONE, sim_time)


def test_evaluate_refuses_a_rate_below_one_and_with_a_protocol(capsys):
    assert evaluate.main(["--scenario", DEFAULT, "--planner", "direct", "--guide-every", "0"]) == 2
    assert "--guide-every must be >= 1" in capsys.readouterr().err
    # The study does not pass the rate on: refused, not silently flown every tick.
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(["--protocol", "quick", "--guide-every", "2"])
    assert exit_.value.code == 2 and "--guide-every" in capsys.readouterr().err


def test_evaluate_staggers_the_drones_and_reports_the_rate(monkeypatch):
    """In process, one short mission: every drone's guide at the rate, its phase its id modulo it."""
    built = []
    real = planner_settings.make_planner

    def recorded(*args, **kwargs):
        planner = real(*args, **kwargs)
        built.append((kwargs["agent_id"], planner.guide.config.route_every, planner.guide.config.route_phase))
        return planner

    monkeypatch.setattr(planner_settings, "make_planner", recorded)
    guided = resolve(DRONE, True, planner="direct", goal_source="scan_guide", guide_every=3)
    report = missions.evaluate(DEFAULT, [1], guided, timeout_s=0.5, quiet=True)
    assert report["guide_every"] == 3 and report["goal_source"] == "scan_guide"
    flown = built[1:]  # the first is evaluate's check before the sweep
    assert sorted(flown) == [(i, 3, i % 3) for i in range(len(flown))] and len(flown) >= 3
    monkeypatch.undo()
    direct = resolve(DRONE, True, planner="direct")
    assert missions.evaluate(DEFAULT, [1], direct, timeout_s=0.1, quiet=True)["guide_every"] == 1


def test_the_learned_planner_searches_its_route_every_other_tick_in_real_time_only():
    learned = ["--planner", "learned", "--checkpoint", "m.pt"]
    assert swarm_settings(learned, sim_time=False).guide_every == REAL_TIME_GUIDE_EVERY == 2
    assert swarm_settings(learned, sim_time=True).guide_every == 1  # sim time: every tick, as measured
    assert swarm_settings(["--planner", "direct"], sim_time=False).guide_every == 1
    assert swarm_settings([*learned, "--guide-every", "3"], sim_time=False).guide_every == 3  # given: kept
    flags = swarm_settings(learned, sim_time=False).to_argv()
    assert flags[flags.index("--guide-every") + 1] == "2"
