"""launch/swarm.py's security (comms/security.py) end to end: real router, world and agents on loopback,
and an intruder process that tries to freeze drone 3 with well-formed trajectories."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from comms import probe
from comms.session import ZenohOptions

ROOT = Path(__file__).resolve().parents[2]
SWARM = ROOT / "launch" / "swarm.py"
SCENARIO = ROOT / "scenarios" / "empty-crossing.yaml"  # 4 drones, no obstacles, about 4 s of sim time


def start_swarm(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", "--planner", "direct",
         "--scenario", str(SCENARIO), *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip


def read_until_attach(swarm: subprocess.Popen, lines: list[str]) -> tuple[str, Path]:
    """The endpoint and the monitor config swarm.py prints on one line, before any agent starts."""
    for line in swarm.stdout:
        lines.append(line)
        if "router at " in line:
            endpoint = line.split("router at ")[1].split()[0]
            return endpoint, Path(line.split("--config ")[1].split(")")[0])
    raise AssertionError("swarm.py never printed its endpoint:\n" + "".join(lines))


def finish(swarm: subprocess.Popen, lines: list[str], timeout: float = 120) -> tuple[str, dict]:
    try:
        swarm.wait(timeout=timeout)  # its output is a few lines (--quiet): the pipe never fills
    except subprocess.TimeoutExpired:
        os.killpg(swarm.pid, signal.SIGINT)
        swarm.wait(timeout=60)
    text = "".join(lines) + swarm.stdout.read()  # what the line iterator had buffered, too
    assert "run folder " in text, text
    results = sorted(Path(text.split("run folder ")[1].split()[0]).glob("result.json"))
    assert swarm.returncode == 0 and results, text
    return text, json.loads(results[0].read_text())


def fly_beside_probe(
    tmp_path: Path, swarm_args: list[str], role: str, *probe_args: str, probe_ends: bool = False
) -> tuple[str, dict, str]:
    """A swarm run with a comms/probe.py process beside it holding the run's monitor credentials, started
    once swarm.py prints where to attach: (swarm's output, its result, the probe's stderr). With
    `probe_ends` the probe's own end is awaited (it sends a fixed count) before its stderr is read."""
    swarm = start_swarm(tmp_path / "runs", *swarm_args)
    lines: list[str] = []
    outsider = None
    try:
        _, monitor = read_until_attach(swarm, lines)
        started = time.monotonic()
        while not monitor.is_file():  # written just before the line is printed; be safe anyway
            assert time.monotonic() - started < 10
            time.sleep(0.01)
        outsider = probe.spawn(role, ZenohOptions(config_path=str(monitor)), *probe_args)
        text, result = finish(swarm, lines)
        if probe_ends:
            outsider.wait(timeout=60)
        return text, result, probe.stderr_of(outsider)
    finally:
        if outsider is not None:
            probe.stop(outsider)
        if swarm.poll() is None:
            os.killpg(swarm.pid, signal.SIGKILL)
            swarm.wait()


def test_a_secured_run_completes_with_private_per_run_credentials(tmp_path):
    swarm = start_swarm(tmp_path / "runs", "--sim-time")
    lines: list[str] = []
    endpoint, monitor = read_until_attach(swarm, lines)
    text, result = finish(swarm, lines)
    run = monitor.parent
    assert result["success"] and result["zenoh"] == {"secured": True, "mode": "client"}, text
    assert "secured: per-run credentials" in text and "insecure" not in text
    assert stat.S_IMODE(os.stat(run / "secrets").st_mode) == 0o700
    for path in [monitor, run / "secrets" / "users.txt", *(run / "secrets").glob("*.json5")]:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600, path
    users = sorted(line.split(":")[0] for line in (run / "secrets" / "users.txt").read_text().splitlines())
    assert users == ["agent-0", "agent-1", "agent-2", "agent-3", "launcher", "monitor", "world"]
    opts = ZenohOptions(config_path=str(monitor))  # zenoh.Config.from_file underneath
    assert opts.user() == "monitor" and opts.endpoints() == [endpoint]
    assert opts.to_config().get_json("mode") == '"client"'
    # No password on any command line (ps shows those): the children got a config file's path.
    assert all(p.split(":")[1] not in text for p in (run / "secrets" / "users.txt").read_text().splitlines())


@pytest.mark.parametrize("insecure", [False, True], ids=["secured", "insecure"])
def test_an_intruder_with_the_monitor_config_cannot_steer_a_drone(tmp_path, insecure):
    # Real time, so that the intruder (ready about a second after the router) is in well before drone 3
    # (4 s from its goal) arrives; --timeout 8: the insecure run (drone 3 frozen) ends at 8 s, not 30.
    text, result, sent = fly_beside_probe(
        tmp_path, ["--timeout", "8", *(["--insecure"] if insecure else [])],
        "spoof", "--id", "3", "--hz", "200", "--count", "0", "--mark", "666",
    )  # fmt: skip
    assert "spoof: sent" in sent, sent
    reached = [a["reached"] for a in result["agents"]]
    # The world keeps each taken plan's plan_ms: the intruder's mark (666) shows whether it got in.
    intruded = result["measurements"]["plan_ms"]["max"] == 666.0
    if insecure:
        # The attack works without the ACL (so this test can see it): drone 3 is held where it was.
        assert "--insecure: no authentication and no access control" in text
        assert result["zenoh"] == {"secured": False, "mode": "peer"}
        assert reached == [True, True, True, False] and intruded, text
    else:
        assert reached == [True, True, True, True] and result["success"] and not intruded, text


@pytest.mark.slow
@pytest.mark.parametrize("insecure", [False, True], ids=["secured", "insecure"])
def test_ten_thousand_malformed_messages_crash_nothing(tmp_path, insecure):
    """10^4 malformed messages (comms/probe.py garbage_payloads: not msgpack, truncated, wrong schema,
    lying array shapes, NaNs) from an outside client with the monitor's credentials, on drone 3's traj
    and layer keys and the world's clock, during a live run: secured, the router refuses them (nobody
    counts one); insecure, they reach the world and the agents, which count them and fly on."""
    text, result, sent = fly_beside_probe(
        tmp_path, ["--timeout", "15", *(["--insecure"] if insecure else [])],
        "garbage", "--id", "3", "--hz", "5000", "--count", "10000", probe_ends=True,
    )  # fmt: skip
    assert "garbage: sent 10000" in sent, sent
    assert result["success"], text  # every drone reached its goal
    processes = result["processes"]
    assert all(p["exit_code"] == 0 for p in processes.values()), processes  # zero crashes
    m = result["measurements"]

    def total(counter: str) -> int:  # the world's count and every agent's
        return m["messages"]["world"][counter] + sum(a["messages"][counter] for a in m["agents"].values())

    counted = total("dropped_invalid")
    assert total("handler_errors") == 0
    if insecure:
        assert counted > 0, m  # they got in, and were counted, not acted on
    else:
        assert counted == 0, m  # refused at the router
