"""Process faults through launch/swarm.py (real router, world and agent processes on loopback): seeded
random kills, a SIGSTOPped agent, the world's death; and the flags' validation (in process)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from launch import swarm
from launch.fault_bench import lanes_scenario as lanes
from launch.swarm import KillRandomSpec
from tests.launch.test_swarm import ROOT, processes_mentioning, run_swarm

EMPTY_CROSSING = str(ROOT / "scenarios" / "empty-crossing.yaml")


def scenario(tmp_path: Path, text: str) -> str:
    path = tmp_path / "lanes.yaml"
    path.write_text(text + "\n")
    return str(path)


# --- specs and validation (no processes) ----------------------------------------------------------


def test_kill_random_draws_the_same_agents_and_times_for_a_seed() -> None:
    spec = KillRandomSpec.parse("0.25@1:3")
    drawn = spec.draw(8, seed=0)
    assert len(drawn) == 2 and drawn == spec.draw(8, seed=0)
    assert all(1.0 <= k.at_s <= 3.0 for k in drawn) and len({k.agent for k in drawn}) == 2
    assert [spec.draw(8, seed=s) for s in range(1, 6)] != [drawn] * 5
    assert len(KillRandomSpec.parse("0.5").draw(5, 0)) == 3  # rounded half up
    with pytest.raises(ValueError, match="kills no agent"):
        KillRandomSpec.parse("0.05").draw(8, 0)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--stop", "1@2"], "ID@SECONDS:DURATION"),
        (["--stop", "1@2:0"], "positive duration"),
        (["--kill-random", "1.5"], "FRACTION must be in (0, 1]"),
        (["--kill-random", "0.25@3:1"], "FROM <= TO"),
        (["--kill-world", "-1"], "sim seconds >= 0"),
        (["--partition", "0-1"], "GROUPS@START:DURATION"),
    ],
)
def test_bad_fault_flags_are_usage_errors(
    argv: list[str], message: str, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(SystemExit) as info:
        swarm.parse_args(["--scenario", EMPTY_CROSSING, *argv])
    assert info.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--stop", "4@1:1"], "--stop names agent 4: there are only agents 0..3"),
        (["--partition", "0-1/2-5@1:1"], "--partition names agent 5"),
        (["--kill-random", "0.1"], "kills no agent"),
        (["--loss-burst", "3"], "--loss-burst needs --loss"),
    ],
)
def test_faults_that_do_not_fit_the_run_fail_before_any_process(
    tmp_path: Path, argv: list[str], message: str, capsys: pytest.CaptureFixture
) -> None:
    code = swarm.main(["--scenario", EMPTY_CROSSING, "--out", str(tmp_path / "runs"), *argv])
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_partitions_and_faults_make_one_timeline() -> None:
    from comms.faults import FaultConfig, Partition

    config = FaultConfig(partitions=(Partition.parse("0-1@1:2"), Partition.parse("3@9:1")), tick_hz=15.0)
    listed = swarm.partition_faults(config, t_end=4.0)  # the second never began
    assert [(f["kind"], f["t"], f["tick"]) for f in listed] == [("partition", 1.0, 15), ("heal", 3.0, 45)]
    kill = {"kind": "kill", "t": 2.0, "tick": 30, "agent": 2}
    world = [{"kind": "killed", "t": 2.0, "tick": 31, "agent": 2}, {"kind": "reached", "t": 0.5, "agent": 0}]
    line = swarm.timeline(world, [*listed, kill])
    assert [(e["source"], e["kind"]) for e in line] == [
        ("world", "reached"),
        ("faults", "partition"),
        ("faults", "kill"),  # a fault before the world's record of the same time: cause, then effect
        ("world", "killed"),
        ("faults", "heal"),
    ]


# --- real processes -------------------------------------------------------------------------------


@pytest.mark.slow
def test_killing_a_quarter_of_eight_agents_at_seeded_times(tmp_path: Path) -> None:
    lanes8 = scenario(tmp_path, lanes(8, 6.0, 3.5, 20))
    proc, result = run_swarm(tmp_path, "--scenario", lanes8, "--sim-time", "--kill-random", "0.25@1:2.5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    expected = KillRandomSpec(0.25, 1.0, 2.5).draw(8, seed=0)  # the fault seed defaults to the run's
    victims = {k.agent for k in expected}
    kills = [f for f in result["faults"] if f["kind"] == "kill"]
    assert [(f["agent"], f["at_s"]) for f in kills] == [(k.agent, k.at_s) for k in expected]
    assert all(f["t"] >= f["at_s"] and "--kill-random" in f["detail"] for f in kills)
    for a in result["agents"]:
        if a["id"] in victims:
            assert a["status"] == "killed" and a["killed"]["reason"] == "killed"
        else:
            assert a["reached"] and not a["collided"], a  # survivors' outcomes: all reached
    processes = result["processes"]
    for name, p in processes.items():
        if name in {f"agent-{v}" for v in victims}:
            assert p["killed_on_purpose"] and p["exit_code"] == -9
        else:
            assert p["exit_code"] == 0 and not p["killed_on_purpose"], (name, p)  # no crash elsewhere
    # Each survivor saw each victim leave its graph.
    for i, stats in result["measurements"]["agents"].items():
        if int(i) not in victims:
            drops = {
                e["peer"]
                for e in stats["peer_events"]
                if e["event"] == "dropped" and e["reason"] == "presence"
            }
            assert victims <= drops, (i, stats["peer_events"])
    # One timeline: each kill before the world's record of it.
    line = [(e["source"], e["kind"], e["agent"]) for e in result["timeline"]]
    for v in victims:
        assert line.index(("faults", "kill", v)) < line.index(("world", "killed", v))
    assert [e["t"] for e in result["timeline"]] == sorted(e["t"] for e in result["timeline"])
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_sigstop_one_agent_for_three_seconds_then_sigcont(tmp_path: Path) -> None:
    # Real time, lanes long enough (about 7 s of flight) for the SIGCONT to come before the end.
    long_lanes = scenario(tmp_path, lanes(4, 7.0, 2.0, 30))
    proc, result = run_swarm(tmp_path, "--scenario", long_lanes, "--stop", "1@0.5:3")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    stop, cont = (next(f for f in result["faults"] if f["kind"] == kind) for kind in ("stop", "cont"))
    assert stop["agent"] == cont["agent"] == 1 and cont["detail"] == "--stop: SIGCONT"
    assert 3.0 <= cont["wall"] - stop["wall"] < 4.0
    assert all(a["reached"] for a in result["agents"] if a["id"] != 1)  # the others fly on
    # Hung past the lease: the world lost it (and held it on its last trajectory); its neighbours
    # dropped it from their graphs about one lease after the SIGSTOP.
    hung = result["agents"][1]
    assert hung["status"] == "lost", hung
    line = [(e["source"], e["kind"], e["agent"]) for e in result["timeline"]]
    assert line.index(("faults", "stop", 1)) < line.index(("world", "lost", 1))
    for i in ("0", "2", "3"):
        events = result["measurements"]["agents"][i]["peer_events"]
        drop = next(e for e in events if e["peer"] == 1 and e["event"] == "dropped")
        assert 0.0 < drop["wall"] - stop["wall"] < 3.0, drop
    # No process crashed, the stopped one included: after SIGCONT it stopped cleanly.
    assert {name: p["exit_code"] for name, p in result["processes"].items()} == dict.fromkeys(
        result["processes"], 0
    )
    assert not processes_mentioning(str(tmp_path))


@pytest.mark.slow
def test_killing_the_world_mid_run_every_agent_exits_within_the_bound(tmp_path: Path) -> None:
    proc, result = run_swarm(tmp_path, "--scenario", EMPTY_CROSSING, "--sim-time", "--kill-world", "1.5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (fault,) = result["faults"]
    assert fault["kind"] == "kill_world" and fault["t"] >= 1.5
    exits = fault["agents_exit_s"]
    assert set(exits) == {"0", "1", "2", "3"}
    assert all(v is not None and v <= swarm.WORLD_LOSS_EXIT_BOUND_S for v in exits.values()), exits
    for name, p in result["processes"].items():
        if name.startswith("agent-"):
            assert p["exit_code"] == 0 and not p["killed_on_purpose"]  # by themselves, cleanly
    assert result["processes"]["world"]["killed_on_purpose"]
    assert {s["exit_reason"] for s in result["measurements"]["agents"].values()} == {"world_gone"}
    # The partial result: what the launcher saw of the world until its death.
    assert result["completed"] is False and not result["success"] and "partial" in result
    assert result["ticks"] > 0 and all(a["status"] == "flying" for a in result["agents"])
    assert json.loads(json.dumps(result["timeline"]))[0]["kind"] == "kill_world"
    assert not processes_mentioning(str(tmp_path))
