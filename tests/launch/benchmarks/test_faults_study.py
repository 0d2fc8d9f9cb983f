"""The fault study (launch/benchmarks/fault_study.py): its grid and flags, success with the drones a
process fault took out excused, the summary's Wilson intervals and differences against clean, the
resume on synthetic rows, and one real sim-time mission through launch/swarm.py."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import pytest

from launch.benchmarks import fault_study as fs
from launch.benchmarks import faults
from launch.evaluation.study import wilson_interval

FOREST = fs.Scene("forest", "scenarios/forest-d10-n8.yaml", (0, 1))


def _mission(condition: str, clock: str = "auto", seed: int = 0) -> fs.Mission:
    c = fs.CONDITIONS[condition]
    return fs.Mission(FOREST, seed, "expert", c, c.clock if clock == "auto" else clock, None)


def test_each_condition_flies_its_flags_in_its_clock() -> None:
    args = {name: _mission(name, seed=3).swarm_args(8) for name in fs.CONDITIONS}
    assert "--sim-time" in args["clean"] and "--tick-deadline" not in args["clean"]
    assert "--sim-time" not in args["clean-rt"] and "--sim-time" not in args["delay"]
    assert args["delay"][-4:] == ["--delay-ms", "50", "--jitter-ms", "20"]
    assert args["loss"][-2:] == ["--loss", "0.1"] and "--tick-deadline" in args["loss"]
    assert args["loss"][args["loss"].index("--tick-deadline") + 1] == "1"
    assert args["delay-loss"][-6:] == ["--delay-ms", "50", "--jitter-ms", "20", "--loss", "0.1"]
    assert "--tick-deadline" not in args["delay-loss"]  # real time: no tick deadline
    assert args["partition"][-2:] == ["--partition", "0-3/4-7@2:2"]
    assert args["kill"][-2:] == ["--kill-random", "0.25"] and "--sim-time" in args["kill"]
    assert args["stop"][-2:] == ["--stop", "3@2:3"] and "--sim-time" in args["stop"]
    assert all("--no-record" in a for a in args.values())
    # --clock sim puts the real-time conditions in sim time, with the loss's tick deadline
    forced = _mission("delay-loss", clock="sim").swarm_args(8)
    assert "--sim-time" in forced and "--tick-deadline" in forced
    assert fs._halves(2) == "0/1" and fs._halves(5) == "0-1/2-4"


def test_the_grid_and_its_seeds() -> None:
    scenes = fs.apply_seeds(fs.parse_scenes("forest,corridor"), [])
    assert scenes[0].seeds == tuple(range(20)) and scenes[1].seeds == tuple(range(1000, 1010))
    scenes = fs.apply_seeds(fs.parse_scenes("forest,corridor"), ["0-1", "corridor=1000"])
    assert [s.seeds for s in scenes] == [(0, 1), (1000,)]
    missions = fs.plan_missions(scenes, ["learned", "expert"], list(fs.CONDITIONS))
    assert len(missions) == 3 * 2 * len(fs.CONDITIONS)
    assert len({m.key for m in missions}) == len(missions)
    with pytest.raises(fs.FaultStudyError, match="unknown wind"):
        fs.parse_names("clean,wind", list(fs.CONDITIONS), "--conditions")
    with pytest.raises(fs.FaultStudyError, match="no scene 'lake'"):
        fs.apply_seeds(scenes, ["lake=1"])
    with pytest.raises(fs.FaultStudyError, match="neither"):
        fs.parse_scenes("moon")


def _result(reached: list[bool], faults_: list[dict[str, Any]] = (), collided: tuple[int, ...] = ()) -> dict:
    agents = [
        {"id": i, "reached": r, "collided": i in collided, "status": "reached" if r else "killed"}
        for i, r in enumerate(reached)
    ]
    return {
        "agents": agents,
        "success": all(reached) and not collided,
        "faults": list(faults_),
        "t_end": 9.0,
        "mean_travel_time_s": 7.5,
        "answers": {"0": {"asked": 10, "answered": 9}, "1": {"asked": 10, "answered": 10}},
    }


def test_a_drone_a_process_fault_took_out_is_excused() -> None:
    killed = _result([True, False, True], [{"kind": "kill", "agent": 1, "t": 2.0}])
    o = fs.outcome(killed)
    assert o["success"] and not o["world_success"] and (o["reached"], o["taken_out"]) == (2, 1)
    assert o["answered"] == pytest.approx(19 / 20)
    # a drone that did not arrive and was not faulted is a failure; so is any collision
    assert not fs.outcome(_result([True, False, True], [{"kind": "kill", "agent": 0}]))["success"]
    assert not fs.outcome(_result([True, True], collided=(0,)))["success"]
    hung = fs.outcome(_result([False, True], [{"kind": "stop", "agent": 0}, {"kind": "cont", "agent": 0}]))
    assert hung["success"] and hung["taken_out"] == 1


def _row(condition: str, seed: int, success: bool, reached: int, planner: str = "expert", **kw: Any) -> dict:
    row = {
        "scene": "forest", "seed": seed, "planner": planner, "condition": condition,
        "clock": fs.CONDITIONS[condition].clock, "tick_deadline_s": None, "n": 8, "success": success,
        "world_success": success, "reached": reached, "taken_out": 0, "collided": 0, "travel_time_s": 10.0,
        "t_end_s": 12.0, "answered": 1.0, "wall_s": 30.0, "run_dir": f"runs/x/{seed}", "flags": "",
    }  # fmt: skip
    row.update(kw)
    return row


def test_summary_rates_wilson_intervals_and_difference_against_clean() -> None:
    rows = [_row("clean", s, True, 8) for s in range(4)]
    rows += [_row("loss", s, s < 2, 8 if s < 2 else 6) for s in range(3)]  # seed 3 not flown yet
    rows += [_row("kill", 0, True, 6, taken_out=2), _row("kill", 1, False, 5, taken_out=2)]
    rows += [_row("delay", 0, True, 8)]  # real time: no clean-rt row, so no difference
    lines = {s["condition"]: s for s in fs.summarise(rows)}
    loss = lines["loss"]
    assert (loss["missions"], loss["successes"]) == (3, 2)
    assert (loss["success_lo95"], loss["success_hi95"]) == pytest.approx(wilson_interval(2, 3))
    assert (loss["reached"], loss["drones"]) == (22, 24)
    assert (loss["reached_lo95"], loss["reached_hi95"]) == pytest.approx(wilson_interval(22, 24))
    # against clean on the three seeds both have: 2/3 - 3/3, 22/24 - 24/24
    assert loss["baseline"] == "clean" and loss["paired_missions"] == 3
    assert loss["success_diff_vs_clean"] == pytest.approx(-1 / 3)
    assert loss["reached_diff_vs_clean"] == pytest.approx(22 / 24 - 1)
    kill = lines["kill"]  # the taken-out drones leave the denominator
    assert (kill["reached"], kill["drones"], kill["successes"]) == (11, 12, 1)
    assert lines["clean"]["success_diff_vs_clean"] == 0.0
    assert lines["delay"]["baseline"] is None and lines["delay"]["success_diff_vs_clean"] is None
    assert math.isnan(fs._reached_rate([]))


def test_a_rerun_skips_the_missions_in_the_csv(tmp_path: Path) -> None:
    scenes = [fs.Scene("forest", "scenarios/forest-d10-n8.yaml", (0, 1))]
    missions = fs.plan_missions(scenes, ["learned", "expert"], ["clean", "loss"])
    flown: list[tuple] = []

    def flyer(mission: fs.Mission, out_dir: Path, **_kw: Any) -> dict:
        flown.append(mission.key)
        if mission.seed == 1 and mission.planner == "expert" and mission.condition.name == "loss":
            raise RuntimeError("swarm.py exited 1")  # no row: a rerun flies it again
        return _row(mission.condition.name, mission.seed, True, 8, planner=mission.planner)

    lines: list[str] = []
    first = fs.run_study(missions, tmp_path, flyer=flyer, say=lines.append)
    assert (first["flown"], first["skipped"], len(first["failed"])) == (7, 0, 1)
    assert len(fs.read_rows(tmp_path / "missions.csv")) == 7
    assert any(line.startswith("[1/8] forest seed 0 learned clean (sim time): SUCCESS 8/8") for line in lines)
    assert first["summary"].exists() and first["plot"].exists() and first["plot"].stat().st_size > 1000
    with first["summary"].open() as f:
        summary = list(csv.DictReader(f))
    assert len(summary) == 4 and summary[0]["success_rate"] == "1"

    flown.clear()
    second = fs.run_study(missions, tmp_path, flyer=flyer, say=lines.append)
    assert (second["flown"], second["skipped"]) == (0, 7) and len(flown) == 1  # only the failed one
    assert lines[-2].startswith("fault study: 7 of 8 missions already in")

    # a row cut off mid-write (the study killed) is dropped and flown again
    text = (tmp_path / "missions.csv").read_text()
    (tmp_path / "missions.csv").write_text(text[:-5])
    assert len(fs.read_rows(tmp_path / "missions.csv")) == 6
    (tmp_path / "missions.csv").write_text("a,b\n1,2\n")
    with pytest.raises(fs.FaultStudyError, match="other columns"):
        fs.read_rows(tmp_path / "missions.csv")


def test_the_sub_mode_is_reached_from_faults_and_its_options_listed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        faults.main(["--help"])
    out = capsys.readouterr().out
    assert all(f in out for f in ("--scenes", "--planners", "--conditions", "--clock", "--dry-run"))
    assert (
        faults.main(
            ["study", "--seeds", "forest=3", "--scenes", "forest", "--conditions", "stop", "--dry-run"]
        )
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[0].startswith("todo forest seed 3 learned stop (sim time): launch/swarm.py")
    assert out[0].endswith("--sim-time --no-record --stop 3@2:3")
    assert faults.main(["study", "--conditions", "wind", "--dry-run"]) == 2


def test_one_real_mission_through_swarm_py(tmp_path: Path) -> None:
    """Two direct drones in lanes, clean, sim time (a few seconds); the rerun flies nothing."""
    scenario = tmp_path / "lanes-2.yaml"
    scenario.write_text(faults.lanes_scenario(2, half_length=3.0, timeout_s=10.0))
    scene = fs.apply_seeds(fs.parse_scenes(str(scenario)), ["0"])
    missions = fs.plan_missions(scene, ["direct"], ["clean"])
    done = fs.run_study(missions, tmp_path / "study", say=lambda _line: None)
    assert (done["flown"], done["failed"]) == (1, [])
    (row,) = fs.read_rows(tmp_path / "study" / "missions.csv")
    assert (
        row["success"] and row["world_success"] and (row["reached"], row["n"], row["collided"]) == (2, 2, 0)
    )
    assert row["clock"] == "sim" and 0 < row["travel_time_s"] < 10
    assert (tmp_path / "study" / row["run_dir"] / "result.json").is_file()
    assert (tmp_path / "study" / "success.png").is_file()
    again = fs.run_study(missions, tmp_path / "study", say=lambda _line: None)
    assert (again["flown"], again["skipped"]) == (0, 1)
