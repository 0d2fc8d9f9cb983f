"""launch/evaluation/study.py: the success-rate and travel-time study (Wilson intervals, the protocols'
conditions, a resumable missions CSV, the missing-model error) and one tiny study flown end to end."""

from __future__ import annotations

import csv
import dataclasses
import math
import types

import pytest

from agent.planners.shipped import STUDY_MODELS
from launch.collect import DEFAULT_SCENARIO
from launch.evaluate import main as evaluate_main
from launch.evaluation import runners as mission_runners
from launch.evaluation import study
from launch.evaluation.study import (
    PROTOCOLS,
    Condition,
    FlightOptions,
    MissionError,
    Protocol,
    StudyError,
    derive_scenario,
    plan_missions,
    planner_specs,
    read_rows,
    run_study,
    summarise,
    wilson_interval,
)
from world.scenarios import expand, load_scenario

# One condition (2 drones, 5 %), one mission in each default scene, cut at 0.3 s sim (5 ticks).
TINY = Protocol("tiny", (2,), (0.05,), base_n=2, base_density=0.05, missions=2, timeout_s=0.3)


def test_wilson_interval_matches_known_values():
    # At 95 %: the textbook 0/10, 5/10 and 10/10, and 1/50 from the formula by hand.
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.72247, 1.0), abs=1e-5)
    assert wilson_interval(1, 50) == pytest.approx((0.00354, 0.10496), abs=1e-5)  # worked by hand
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_wilson_interval_agrees_with_scipy():
    stats = pytest.importorskip("scipy.stats")
    for n in (1, 7, 25, 50):
        for k in range(n + 1):
            ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
            assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_the_paper_protocol_has_its_conditions_and_fifty_missions_each():
    paper = PROTOCOLS["paper"]
    conditions = paper.conditions()
    assert [(c.n_agents, c.density) for c in conditions] == [
        (4, 0.10), (8, 0.10), (12, 0.10), (16, 0.10), (20, 0.10), (25, 0.10),
        (8, 0.05), (8, 0.15), (8, 0.20), (8, 0.25),
    ]  # fmt: skip
    scenes = [load_scenario(f) for f in (study.ROOT / p for p in study.DEFAULT_SCENES)]
    specs = planner_specs(["direct", "expert"], {})
    assert [s.budget_s for s in specs] == [None, 0.35]  # the paper's MADER budget
    missions = plan_missions(paper, scenes, specs, FlightOptions())
    assert len(missions) == 10 * 50 * 2 and len({m.key for m in missions}) == len(missions)
    one = [m for m in missions if m.condition == Condition(25, 0.10) and m.planner == "expert"]
    assert sorted(m.scenario.name for m in one).count("forest-d10-n8") == 25
    assert sorted({m.seed for m in one}) == list(range(1000, 1025))
    assert all(m.scenario.agents.count == 25 and m.scenario.world.config.density == 0.10 for m in one)

    quick = PROTOCOLS["quick"]
    assert set(quick.conditions()) < set(conditions)
    assert {c.n_agents for c in quick.conditions() if c.density == 0.10} >= {4, 16}
    assert {c.density for c in quick.conditions() if c.n_agents == 8} >= {0.05, 0.20}


def test_a_derived_condition_expands_to_its_drones_and_density():
    forest = load_scenario(DEFAULT_SCENARIO)
    derived = derive_scenario(forest, Condition(12, 0.20), timeout_s=5.0)
    expanded = expand(derived, seed=1000)
    assert expanded.n_agents == 12 and derived.timeout_s == 5.0
    assert expanded.density == pytest.approx(0.20, abs=0.01)
    assert forest.agents.count == 8 and forest.world.config.density == 0.10  # the base is untouched
    with pytest.raises(StudyError, match="no obstacle density"):
        derive_scenario(load_scenario(study.ROOT / "scenarios/empty-crossing.yaml"), Condition(4, 0.1))


def test_a_model_planner_defaults_to_its_shipped_model(tmp_path, monkeypatch):
    shipped, other = tmp_path / "m-no_gnn.pt", tmp_path / "other.pt"
    shipped.write_bytes(b"")
    other.write_bytes(b"")
    monkeypatch.setitem(STUDY_MODELS, "no_gnn", shipped)
    (spec,) = planner_specs(["no_gnn"], {})
    assert spec.checkpoint == str(shipped) and spec.runtime == "learned"
    (spec,) = planner_specs(["no_gnn"], {"no_gnn": str(other)})  # --checkpoint wins
    assert spec.checkpoint == str(other)
    assert STUDY_MODELS["learned"] == study.ROOT / "models" / "forest-d10-n8.pt"


def test_a_model_planner_without_its_model_is_an_error_naming_it(tmp_path, capsys, monkeypatch):
    for name in study.MODEL_PLANNERS:  # as on a clone where none ships
        monkeypatch.setitem(STUDY_MODELS, name, tmp_path / f"absent-{name}.pt")
    message = r"'no_gnn' needs its trained model.*--checkpoint no_gnn=PATH.*--ablation no_gnn"
    with pytest.raises(StudyError, match=message):
        planner_specs(["expert", "no_gnn"], {})
    with pytest.raises(StudyError, match=r"'learned': model file .*missing\.pt not found"):
        planner_specs(["learned"], {"learned": str(tmp_path / "missing.pt")})
    with pytest.raises(StudyError, match="NAME=PATH"):
        study.parse_checkpoints(["models/x.pt"])
    out = tmp_path / "study"
    rc = evaluate_main(["--protocol", "quick", "--planners", "direct,pointnetpp", "--out", str(out)])
    assert rc == 2 and "'pointnetpp' needs its trained model" in capsys.readouterr().err
    assert not (out / "missions.csv").exists()  # nothing flown, nothing skipped silently


def test_a_checkpoint_of_another_ablation_is_refused(tmp_path):
    pytest.importorskip("torch")
    from agent.policy.checkpoint import save_checkpoint
    from agent.policy.config import default_config
    from agent.policy.model import PolicyNet

    checkpoint = tmp_path / "with-gnn.pt"
    save_checkpoint(checkpoint, PolicyNet(default_config()))
    with pytest.raises(StudyError, match=r"'no_gnn'.*not that ablation.*gnn=False"):
        run_study(TINY, ["no_gnn"], tmp_path / "out", checkpoints={"no_gnn": str(checkpoint)}, quiet=True)


def _fake_flight(flown: list):
    """Stands in for a flight: the row of a mission where drone 0 reached at 4 s and drone 1 hit a
    trunk; records which missions were flown."""

    def fly(job):
        flown.append(job.mission.key)
        agents = [
            {"reached": True, "travel_time_s": 4.0, "collisions": [], "min_distance_obstacles_m": 0.5,
             "min_distance_agents_m": 2.0},
            {"reached": False, "travel_time_s": None, "collisions": [{"with": "obstacle:0", "t": 1.0}],
             "min_distance_obstacles_m": None, "min_distance_agents_m": 2.0},
        ]  # fmt: skip
        result = {
            "agents": agents, "n_agents": 2, "success": False, "mean_travel_time_s": 4.0, "t_end": 0.3,
            "measurements": {"plan_ms": {"p50": 1.0, "p99": 2.0}, "wall_s": 0.1},
        }  # fmt: skip
        world = types.SimpleNamespace(obstacles=[types.SimpleNamespace(is_dynamic=False)], density=0.05)
        return study.mission_row(job.mission, world, result)

    return fly


def test_a_rerun_skips_the_missions_already_in_the_csv(tmp_path, monkeypatch):
    flown: list = []
    monkeypatch.setattr(mission_runners, "fly_in_process", _fake_flight(flown))
    out = tmp_path / "study"
    first = run_study(TINY, ["direct"], out, quiet=True)
    assert first["flown"] == 2 and len(flown) == 2
    rows = read_rows(out / "missions.csv")
    assert rows[0]["travel_times_s"] == [4.0, None] and rows[0]["collisions_static"] == 1

    again = run_study(TINY, ["direct"], out, quiet=True)
    assert (again["flown"], again["skipped"]) == (0, 2) and len(flown) == 2
    assert len(read_rows(out / "missions.csv")) == 2

    # A mission whose row was cut off mid-write (the process killed) is flown again, alone.
    lines = (out / "missions.csv").read_text().splitlines(keepends=True)
    (out / "missions.csv").write_text("".join(lines[:2]) + lines[2][:25])
    third = run_study(TINY, ["direct"], out, quiet=True)
    assert third["flown"] == 1 and flown[-1] == flown[1]
    assert len(read_rows(out / "missions.csv")) == 2

    # A planner added later flies only its own missions; the others' settings must match.
    run_study(TINY, ["direct", "expert"], out, quiet=True)
    assert len(flown) == 5 and len(read_rows(out / "missions.csv")) == 4
    with pytest.raises(StudyError, match="flown with settings"):
        run_study(TINY, ["direct"], out, timeout_s=1.0, quiet=True)

    # A row written twice (two runs into one folder at once) is counted once.
    csv_text = (out / "missions.csv").read_text()
    (out / "missions.csv").write_text(csv_text + csv_text.splitlines(keepends=True)[-1])
    report = run_study(TINY, ["direct", "expert"], out, quiet=True)
    assert report["flown"] == 0 and sum(line["missions"] for line in report["summary"]) == 4


def test_the_summary_rates_and_travel_times():
    def row(planner, success, times, hits, scenario="forest-d10-n8"):
        return {"planner": planner, "n_agents": 2, "density": 0.1, "scenario": scenario, "success": success,
                "collisions": sum(hits), "reached": sum(t is not None for t in times),
                "travel_times_s": times, "collisions_per_agent": hits}  # fmt: skip

    rows = [row("a", 1, [5.0, 7.0], [0, 0]), row("a", 0, [9.0, None], [1, 0], "corridor-d10-n8")]
    rows += [row("b", 0, [None, None], [0, 0])] * 3
    a, b = summarise(rows)
    assert (a["planner"], a["missions"], a["successes"], a["collision_free"]) == ("a", 2, 1, 1)
    assert (a["success_lo95"], a["success_hi95"]) == pytest.approx(wilson_interval(1, 2))
    # The collided drone's 9 s is not a successful trajectory.
    assert a["travel_time_mean_s"] == pytest.approx(6.0) and a["travel_time_drones"] == 2
    assert a["scenes"] == "corridor-d10-n8:1 forest-d10-n8:1"
    assert b["success_rate"] == 0 and b["collision_free_rate"] == 1 and b["travel_time_mean_s"] is None


def test_a_tiny_study_flies_and_writes_its_csv_summary_and_panels(tmp_path):
    out = tmp_path / "study"
    report = run_study(TINY, ["direct"], out, quiet=True)
    assert report["flown"] == 2
    with (out / "missions.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["scenario"] for r in rows) == ["corridor-d10-n8", "forest-d10-n8"]
    for r in rows:
        assert (r["planner"], r["n_agents"], r["density"], r["seed"]) == ("direct", "2", "0.05", "1000")
        assert float(r["t_end"]) == pytest.approx(0.3, abs=0.07)  # cut at the protocol's timeout
    assert all(len(r["min_distance_agents_m"]) == 2 for r in read_rows(out / "missions.csv"))
    summary = (out / "summary.md").read_text()
    assert "| direct | 2 | 5 % | 2 |" in summary
    assert (
        "## Against the number of drones (density 5 %)" in summary
        and "## Against the obstacle density" in summary
    )
    assert list(csv.DictReader((out / "summary.csv").open()))[0]["missions"] == "2"
    for name in ("panel_n.png", "panel_density.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / name).stat().st_size > 10_000
    assert run_study(TINY, ["direct"], out, quiet=True)["flown"] == 0


def test_single_scenario_usage_is_unchanged(capsys):
    rc = evaluate_main(
        ["--scenario", str(DEFAULT_SCENARIO), "--planner", "direct", "--seeds", "1", "--timeout", "0.2"]
    )
    assert rc == 0 and "forest-d10-n8 (direct): success" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        evaluate_main(["--planner", "direct"])  # --scenario is still required without --protocol
    assert evaluate_main(["--protocol", "quick", "--planners", "direct", "--seeds", "1", "--out", "x"]) == 2
    assert "--seeds belong to single-scenario runs" in capsys.readouterr().err


def test_the_process_pool_flies_and_reports_a_failing_mission_by_name(tmp_path):
    one = dataclasses.replace(TINY, missions=1)  # one mission (the forest's): a pool of one worker
    out = tmp_path / "study"
    assert run_study(one, ["direct"], out, workers=2, quiet=True)["flown"] == 1
    assert [r["scenario"] for r in read_rows(out / "missions.csv")] == ["forest-d10-n8"]
    # A mission that raises in a worker names itself; the rows before it stay in the CSV.
    empty = dataclasses.replace(one, n_sweep=(0,), base_n=0)  # no drones: the world refuses it
    with pytest.raises(MissionError, match=r"forest-d10-n8 direct N=0 density=0.05 seed 1000: ScenarioError"):
        run_study(empty, ["direct"], out, workers=2, quiet=True)
    assert len(read_rows(out / "missions.csv")) == 1


def test_a_study_flies_in_slices_and_only_the_conditions_asked(tmp_path, monkeypatch):
    flown: list = []
    monkeypatch.setattr(mission_runners, "fly_in_process", _fake_flight(flown))
    two = Protocol("two", (2,), (0.05, 0.1), base_n=2, base_density=0.05, missions=2, timeout_s=0.3)
    out = tmp_path / "study"
    first = run_study(two, ["direct"], out, quiet=True, max_missions=3)
    assert first["flown"] == 3 and first["left_for_later"] == 1 and len(read_rows(out / "missions.csv")) == 3
    second = run_study(two, ["direct"], out, quiet=True, max_missions=3)
    assert second["flown"] == 1 and second["skipped"] == 3 and second["left_for_later"] == 0
    asked = [study.parse_condition("2@0.1")]
    only = run_study(two, ["direct"], tmp_path / "only", quiet=True, conditions=asked)
    assert only["flown"] == 2 and {k[3] for k in flown[-2:]} == {0.1}
    with pytest.raises(StudyError, match=r"4@0.05 are not in the two protocol's: 2@0.05, 2@0.1"):
        run_study(two, ["direct"], tmp_path / "x", quiet=True, conditions=[study.parse_condition("4@0.05")])
    with pytest.raises(StudyError, match="N@DENSITY"):
        study.parse_condition("8")


def test_narrow_passages_is_a_setting_of_the_guided_planners_only():
    """A study flown with narrow passages does not mix with one flown without (the CSV's settings
    differ), and the expert's settings do not carry it (it has no scan guide)."""
    scene = load_scenario(DEFAULT_SCENARIO)
    on = study.FlightOptions(narrow_passages=True)
    direct = study.PlannerSpec("direct", "direct")
    expert = study.PlannerSpec("expert", "expert", budget_s=0.35)
    assert study.settings(direct, scene, on)["narrow_passages"] is True
    assert "narrow_passages" not in study.settings(direct, scene, study.FlightOptions())
    assert "narrow_passages" not in study.settings(expert, scene, on)
    planner = study._factory(direct, scene, on)(0)
    assert planner.guide is None  # direct aims straight unless a goal source says otherwise
    guided_options = dataclasses.replace(on, goal_source="scan_memory", corridor=0.3, corridor_share=0.5)
    guided = study._factory(direct, scene, guided_options)(0)
    assert guided.guide.config.narrow_clearances_m == (0.3,)


def test_each_row_resolves_its_defaults_as_sim_time_swarm_runs_do():
    """A learned row flies its model inside the default corridor unless the study's flags say
    otherwise; the flags apply to every direct and learned row, never to the expert's."""
    scene = load_scenario(DEFAULT_SCENARIO)
    learned = study.PlannerSpec("learned", "learned", checkpoint="m.pt")
    direct = study.PlannerSpec("direct", "direct")
    expert = study.PlannerSpec("expert", "expert", budget_s=0.35)
    plain = study.planner_settings(learned, scene, FlightOptions())
    assert (plain.corridor.clearance_m, plain.corridor.share) == (0.3, 0.5)
    assert (plain.guide_every, plain.qp, plain.gnn_layers) == (1, "proxqp", "torch")  # sim time's
    assert study.settings(learned, scene, FlightOptions())["corridor"]["clearance_m"] == 0.3
    assert study.planner_settings(direct, scene, FlightOptions()).corridor is None
    given = FlightOptions(corridor="0.4", corridor_share=1.0, goal_source="scan_guide", guidance="sensed")
    for spec in (learned, direct):
        flown = study.planner_settings(spec, scene, given)
        assert (flown.corridor.clearance_m, flown.corridor.share, flown.goal_source) == (
            0.4,
            1.0,
            "scan_guide",
        )
    flown = study.planner_settings(expert, scene, given)
    assert (flown.corridor, flown.goal_source, flown.guidance, flown.budget_s) == (None, None, "sensed", 0.35)
    off = study.planner_settings(learned, scene, FlightOptions(corridor="off"))
    assert off.corridor is None and "corridor" not in study.settings(
        learned, scene, FlightOptions(corridor="off")
    )
