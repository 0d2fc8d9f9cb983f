"""Process faults through launch/swarm.py (real router, world and agent processes on loopback): seeded
random kills, a SIGSTOPped agent, the world's death; and the flags' validation (in process)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.__main__ import main as agent_main
from comms.faults import KillRandomSpec, faults_from_args
from launch import swarm
from launch.benchmarks.faults import lanes_scenario as lanes
from launch.run import results
from launch.run.config import config_from_args, process_flags
from launch.run.faults import RunFaults, fault_source_lines
from launch.run.supervise import WORLD_LOSS_EXIT_BOUND_S, Outcome, _schedule
from tests.launch.test_swarm import ROOT, processes_mentioning, run_swarm
from world.scenarios import expand, load_scenario

EMPTY_CROSSING = str(ROOT / "scenarios" / "empty-crossing.yaml")
FAULTS_CROSSING = str(ROOT / "scenarios" / "faults-crossing.yaml")
# A faults: block with a setting of every kind (four lanes: agents 0-3).
FILE_FAULTS = """faults:
  delay_ms: 50
  jitter_ms: 10
  loss: 0.1
  loss_burst: 4
  keys: [traj]
  seed: 7
  partitions: ["0-1@1:1"]
  kill: ["3@2"]
  stop: ["2@1:1"]
  kill_world: 9
"""


def scenario(tmp_path: Path, text: str) -> str:
    path = tmp_path / "lanes.yaml"
    path.write_text(text + "\n")
    return str(path)


def with_faults(tmp_path: Path, name: str, block: str = FILE_FAULTS) -> str:
    path = tmp_path / f"{name}.yaml"
    path.write_text(lanes(4, 6.0, 3.5, 20) + block)
    return str(path)


def resolved(argv: list[str]) -> RunFaults:
    """What swarm.py makes of the scenario's faults: block and the flags (no process started)."""
    return config_from_args(swarm.parse_args(["--planner", "direct", *argv])).faults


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
    listed = results.partition_faults(config, t_end=4.0)  # the second never began
    assert [(f["kind"], f["t"], f["tick"]) for f in listed] == [("partition", 1.0, 15), ("heal", 3.0, 45)]
    kill = {"kind": "kill", "t": 2.0, "tick": 30, "agent": 2}
    world = [{"kind": "killed", "t": 2.0, "tick": 31, "agent": 2}, {"kind": "reached", "t": 0.5, "agent": 0}]
    line = results.timeline(world, [*listed, kill])
    assert [(e["source"], e["kind"]) for e in line] == [
        ("world", "reached"),
        ("faults", "partition"),
        ("faults", "kill"),  # a fault before the world's record of the same time: cause, then effect
        ("world", "killed"),
        ("faults", "heal"),
    ]


# --- a scenario's faults: block and the flags ------------------------------------------------------


def test_only_the_flags_on_the_command_line_count_as_given() -> None:
    args = swarm.parse_args(["--scenario", EMPTY_CROSSING, "--delay-ms", "0", "--kill", "1@2"])
    assert args.fault_flags_given == {"delay_ms", "kill"}  # an explicit 0 is given: it overrides a file
    # The others keep their defaults, as before the faults: block.
    assert (args.loss, args.jitter_ms, args.fault_keys, args.fault_seed) == (
        0.0,
        0.0,
        "layer,traj,scan",
        None,
    )
    assert (args.stop, args.partition, args.kill_world, args.kill_random) == ([], [], None, None)
    assert swarm.parse_args(["--scenario", EMPTY_CROSSING]).fault_flags_given == frozenset()


def test_a_files_faults_are_the_faults_its_flags_would_give(tmp_path: Path) -> None:
    from_file = resolved(["--scenario", with_faults(tmp_path, "file")])
    flags = ["--delay-ms", "50", "--jitter-ms", "10", "--loss", "0.1", "--loss-burst", "4", "--fault-keys"]
    flags += ["traj", "--fault-seed", "7", "--partition", "0-1@1:1", "--kill", "3@2", "--stop", "2@1:1"]
    from_flags = resolved(["--scenario", with_faults(tmp_path, "plain", ""), *flags, "--kill-world", "9"])
    assert from_file.network == from_flags.network and from_file.network.seed == 7
    assert [k[0] for k in from_file.kills] == [k[0] for k in from_flags.kills]
    assert [s[0] for s in from_file.stops] == [s[0] for s in from_flags.stops]
    assert from_file.kill_world == (9.0, "faults.kill_world", "scenario")
    assert from_flags.kill_world == (9.0, "--kill-world", "flag")
    assert set(from_file.origins) == set(from_flags.origins)
    assert set(from_file.origins.values()) == {"scenario"} and set(from_flags.origins.values()) == {"flag"}
    assert [(s[1], s[2]) for s in from_file.stops] == [("faults.stop", "scenario")]
    # --no-scenario-faults: the block is read (and validated) but nothing of it is injected.
    off = resolved(["--scenario", with_faults(tmp_path, "off"), "--no-scenario-faults", "--kill", "0@1"])
    assert not off.network.active and off.stops == [] and off.kill_world is None
    assert [(k.agent, label) for k, label, _ in off.kills] == [
        (0, "--kill")
    ] and off.ignored.kill_world == 9.0
    assert "not injected: delay_ms 50" in fault_source_lines(off, "f.yaml")[-1]


def test_flags_override_the_files_settings_and_add_to_its_lists(tmp_path: Path) -> None:
    from comms.faults import GilbertElliott

    path = with_faults(tmp_path, "mixed")
    flags = ["--delay-ms", "0", "--gilbert-elliott", "0.05,0.5", "--fault-seed", "3"]
    run = resolved(["--scenario", path, *flags, "--kill", "1@1.5", "--partition", "2@0:1"])
    (traj,) = run.network.per_class.values()  # keys: the file's [traj]
    assert run.network.per_class.keys() == {"traj"} and run.network.seed == 3  # --fault-seed over seed 7
    assert (traj.delay_ms, traj.jitter_ms) == (0.0, 10.0)  # --delay-ms 0 over 50; the file's jitter
    # --gilbert-elliott replaces the file's whole loss model (its loss 0.1 in bursts of 4 too).
    assert traj.loss == 0.0 and traj.gilbert_elliott == GilbertElliott(0.05, 0.5)
    assert run.origins == {
        "delay_ms": "flag",
        "jitter_ms": "scenario",
        "gilbert_elliott": "flag",
        "keys": "scenario",
        "seed": "flag",
        "kill_world": "scenario",
    }
    # The lists: the file's entries, then the flags'.
    assert [(k.agent, label, origin) for k, label, origin in run.kills] == [
        (3, "faults.kill", "scenario"),
        (1, "--kill", "flag"),
    ]
    assert run.partitions == [("faults.partitions", "scenario"), ("--partition", "flag")]
    assert [sorted(p.agents) for p in run.network.partitions] == [[0, 1], [2]]
    # Where each came from, in the output beside `swarm: faults: ...` ...
    from_file, from_flags = fault_source_lines(run, path)
    assert from_file == (
        f"swarm: faults from the scenario file ({path}): delay_ms 50 (overridden by --delay-ms),"
        " jitter_ms 10, loss 0.1 (overridden by --gilbert-elliott),"
        " loss_burst 4 (overridden by --gilbert-elliott), keys traj, seed 7 (overridden by --fault-seed),"
        " partitions 0-1@1.0:1.0, kill 3@2.0, stop 2@1.0:1.0, kill_world 9"
    )
    assert from_flags == (
        "swarm: faults from flags: --delay-ms 0, --gilbert-elliott 0.05,0.5,0.0,1.0, --fault-seed 3,"
        " --partition 2@0.0:1.0, --kill 1@1.5"
    )
    # ... and in what the run injects: each fault's label and origin (result.json `detail`, `origin`).
    assert [(a.kind, a.agent, a.detail, a.origin) for a in _schedule(run)] == [
        ("stop", 2, "faults.stop", "scenario"),
        ("kill", 1, "--kill", "flag"),
        ("kill", 3, "faults.kill", "scenario"),
        ("kill_world", None, "faults.kill_world", "scenario"),
    ]
    listed = results.partition_faults(run.network, t_end=5.0, sources=run.partitions)
    assert [(f["kind"], f["t"], f["detail"], f["origin"]) for f in listed] == [
        ("partition", 1.0, "faults.partitions 0-1@1.0:1.0", "scenario"),
        ("heal", 2.0, "faults.partitions 0-1@1.0:1.0", "scenario"),
        ("partition", 0.0, "--partition 2@0.0:1.0", "flag"),
        ("heal", 1.0, "--partition 2@0.0:1.0", "flag"),
    ]


def test_a_flag_of_the_loss_model_needs_its_own_mates_not_the_files(tmp_path: Path) -> None:
    # The file's loss 0.1 is replaced as a whole: --loss-burst alone is the flags' mistake, named so.
    path = with_faults(tmp_path, "burst", "faults: {loss: 0.1}\n")
    with pytest.raises(ValueError, match="--loss-burst needs --loss"):
        faults_from_args(swarm.parse_args(["--scenario", path, "--loss-burst", "4"]))
    kept = resolved(["--scenario", path, "--delay-ms", "5"]).network.per_class["scan"]
    assert (kept.loss, kept.delay_ms) == (0.1, 5.0)  # no loss flag: the file's loss model stays


@pytest.mark.parametrize(
    "block, message",
    [
        ("faults: {kill: ['4@1']}", "faults.kill names agent 4: there are only agents 0..3"),
        ("faults: {stop: ['1@1:1', '7@2:1']}", "faults.stop names agent 7"),
        ("faults: {partitions: ['0-1|2-5@1:1']}", "faults.partitions names agent 5"),
        ("faults: {kill_random: 0.1}", "faults.kill_random 0.1 of 4 agents kills no agent"),
        ("faults: {delay_ms: -1}", "faults.delay_ms: a delay must be >= 0 ms"),
        ("faults: {kill: '3@1'}", "faults.kill: expected a list of ID@SECONDS strings"),
    ],
)
def test_file_faults_that_do_not_fit_the_run_fail_before_any_process(
    tmp_path: Path, block: str, message: str, capsys: pytest.CaptureFixture
) -> None:
    path = with_faults(tmp_path, "bad", block + "\n")
    code = swarm.main(["--scenario", path, "--out", str(tmp_path / "runs")])
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


# --- real processes -------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_scenario_files_faults_are_injected_and_listed_like_the_flags(tmp_path: Path) -> None:
    block = load_scenario(FAULTS_CROSSING).faults
    (kill,), (stop,), (partition,) = block.kill, block.stop, block.partitions
    # Sim time; a lost scan or traj costs one tick deadline. One more kill from a flag.
    argv = ["--scenario", FAULTS_CROSSING, "--sim-time", "--tick-deadline", "0.2", "--kill", "1@2.0"]
    proc, result = run_swarm(tmp_path, *argv, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"swarm: faults from the scenario file ({FAULTS_CROSSING}): delay_ms 20" in proc.stdout
    assert "swarm: faults from flags: --kill 1@2.0" in proc.stdout
    # The network faults asked for, and whence.
    asked = result["measurements"]["faults"]
    assert asked["seed"] == block.seed and set(asked["classes"]) == set(block.keys)
    assert asked["classes"]["traj"] == {
        "delay_ms": block.delay_ms,
        "jitter_ms": block.jitter_ms,
        "loss": block.loss,
    }
    assert asked["origins"]["delay_ms"] == asked["origins"]["loss"] == "scenario"
    assert asked["partitions"] == [partition.as_dict()]
    # The faults injected: the file's as the flags' would be, each with its origin.
    faults = {(f["kind"], f["agent"]): f for f in result["faults"]}
    assert faults[("kill", kill.agent)]["detail"] == "faults.kill: SIGKILL"
    assert faults[("kill", kill.agent)]["at_s"] == kill.at_s <= faults[("kill", kill.agent)]["t"]
    assert faults[("stop", stop.agent)]["detail"] == f"faults.stop: SIGSTOP for {stop.duration_s:g} s"
    assert faults[("cont", stop.agent)]["detail"].startswith("faults.stop: SIGCONT")
    assert (
        faults[("partition", None)]["t"] == partition.start_s
        and faults[("heal", None)]["t"] == partition.end_s
    )
    assert all(f["origin"] == "scenario" for key, f in faults.items() if key != ("kill", 1))
    assert faults[("kill", 1)]["origin"] == "flag" and faults[("kill", 1)]["detail"] == "--kill: SIGKILL"
    for victim in (kill.agent, 1):
        assert result["agents"][victim]["status"] == "killed"
        assert result["processes"][f"agent-{victim}"]["killed_on_purpose"]
    # The one timeline holds them all, each before the world's record of what it did.
    line = [(e["source"], e["kind"], e["agent"]) for e in result["timeline"]]
    assert {("faults", kind, agent) for kind, agent in faults} <= set(line)
    for victim in (kill.agent, 1):
        assert line.index(("faults", "kill", victim)) < line.index(("world", "killed", victim))
    assert not processes_mentioning(str(tmp_path))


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
    assert all(v is not None and v <= WORLD_LOSS_EXIT_BOUND_S for v in exits.values()), exits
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


def test_agents_give_up_on_lost_neighbours_before_the_world_gives_up_on_them(capsys):
    """Sim time with a short --tick-deadline: the agents' neighbour wait is half of it (a lost layer
    message would otherwise cost the agent every tick); the default deadline leaves the wait alone."""

    def flags(*argv: str) -> list[str]:
        return process_flags(config_from_args(swarm.parse_args(["--planner", "direct", *argv])))

    sim_time = flags("--sim-time", "--tick-deadline", "1.0")
    assert sim_time[sim_time.index("--neighbour-wait-s") + 1] == "0.5"
    assert "--neighbour-wait-s" not in flags("--sim-time")
    assert "--neighbour-wait-s" not in flags("--tick-deadline", "1.0")
    assert (
        agent_main(
            ["--id", "0", "--scenario", str(ROOT / "scenarios" / "default.yaml"), "--neighbour-wait-s", "0"]
        )
        == 2
    )
    assert "neighbour_wait_s" in capsys.readouterr().err


def test_the_partial_result_counts_what_the_world_said_before_it_died(tmp_path: Path) -> None:
    """A killed world's result is rebuilt from its events: reached, collisions, kills and breaches."""
    from world.scenarios import load_scenario

    scenario = load_scenario(EMPTY_CROSSING)
    expanded = expand(scenario)
    events = [
        {"kind": "breach", "agent": 1, "t": 0.5, "partner": "obstacle:0", "detail": ""},
        {"kind": "breach", "agent": 1, "t": 0.9, "partner": "obstacle:2", "detail": ""},
        {"kind": "collision", "agent": 2, "t": 1.0, "partner": "agent:3", "detail": "0.2"},
        {"kind": "reached", "agent": 0, "t": 1.2, "partner": "", "detail": ""},
    ]
    poses = {"statuses": ["reached", "flying", "collided", "collided"][: expanded.n_agents]}
    outcome = Outcome(world_events=events, last_clock={"t": 1.3, "tick": 20}, last_poses=poses)
    config = config_from_args(
        swarm.parse_args(["--scenario", EMPTY_CROSSING, "--sim-time", "--planner", "direct"])
    )
    result = results.partial_result(config, outcome)
    agents = result["agents"]
    assert [a["margin_breaches"] for a in agents] == [0, 2, 0, 0][: expanded.n_agents]
    assert agents[0]["reached"] and agents[0]["travel_time_s"] == 1.2
    assert agents[2]["collided"] and agents[2]["collisions"][0]["with"] == "agent:3"
    assert result["ticks"] == 20 and result["completed"] is False and not result["success"]
