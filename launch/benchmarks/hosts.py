"""`python launch/bench.py hosts`: what a second router costs (swarms across hosts, launch/host.py).

Sections (select with --only):

- `latency`: one-way put-to-handler latency of a layer message (G = 5 float32, 144 B), Bus to Bus between
  two OS processes, secured as a run is (clients with their run credentials, the routers' ACLs): through
  the run's router alone (agent-0 -> router -> agent-1), against through a host's router joined to the
  run's (agent-0 -> host router -> run router -> agent-1). Trials alternate between the two.
- `learned`: a real-time run of 16 learned agents (the shipped model, models/forest-d10-n8.pt, or an
  untrained checkpoint where none ships; the figures are timing) in a 4 x 4 grid where every drone has
  neighbours:
  all behind the launcher's router, against 8 of them behind a host router (`--remote-agents 8-15` and
  launch/host.py on the same machine). Both "hosts" share this machine's cores, so this measures the
  second router, not the spread of the load.

One multi-process run at a time (the machine may be shared). Prints a table; `--json` prints JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from comms import keys, probe
from comms.bus import Bus
from comms.security import HostSecurity, RunSecurity, agent_user
from comms.session import Router, ZenohOptions
from launch.paths import ROOT

GRID_HEAD = """\
version: 1
name: grid-16
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 30
world: {generator: none}
agents:
  placement: explicit
  explicit:
"""


def percentiles_us(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
        "max": round(float(a.max()), 1),
    }


def one_way(sender: ZenohOptions, receiver: ZenohOptions, count: int, hz: float, warmup: int) -> list[float]:
    """Layer messages from `python -m comms.probe bus-stamp` (agent 0, stamping its send time in the tick
    field) to a Bus of ours; both clocks are time.monotonic_ns (one clock on Linux)."""
    arrivals: list[tuple[int, int, int]] = []
    done = threading.Event()

    def on_layer(key: str, msg: dict[str, Any]) -> None:
        now = time.monotonic_ns()
        seq = int(msg["features"][0])
        arrivals.append((seq, int(msg["tick"]), now))
        if seq == count - 1:
            done.set()

    with Bus(receiver, "agent-1") as bus:
        bus.subscribe("layer", keys.layer(0, 1), on_layer)
        proc = probe.spawn("bus-stamp", sender, "--count", str(count), "--hz", str(hz), "--id", "0")
        try:
            done.wait(count / hz + 10.0)
            proc.wait(timeout=10.0)
        finally:
            probe.stop(proc)
    return [(r - s) * 1e-9 for seq, s, r in arrivals if seq >= warmup]


def bench_latency(trials: int, count: int, hz: float) -> dict[str, Any]:
    warmup = min(200, count // 5)
    samples: dict[str, list[float]] = {"one_router": [], "two_routers": []}
    per_trial: dict[str, list[dict]] = {"one_router": [], "two_routers": []}
    with tempfile.TemporaryDirectory() as tmp:
        one = RunSecurity.mint(Path(tmp) / "one", 2)
        two = RunSecurity.mint(Path(tmp) / "two", 2, {"b": [0]})
        with Router(settings=one.router_settings()) as r1, Router(settings=two.router_settings()) as run:
            one.write_client_configs(r1.endpoint)
            two.write_client_configs(run.endpoint)
            host = HostSecurity.setup(
                Path(tmp) / "host", two.host_credentials("b", run.endpoint, run.zid, {})
            )
            with Router(settings=host.router_settings(), connect=[run.endpoint]) as hr:
                host.write_client_configs(hr.endpoint)
                paths = {
                    "one_router": (one.config_path(agent_user(0)), one.config_path(agent_user(1))),
                    "two_routers": (host.config_path(agent_user(0)), two.config_path(agent_user(1))),
                }
                for _ in range(trials):
                    for name, (tx, rx) in paths.items():
                        got = one_way(
                            ZenohOptions(config_path=str(tx)),
                            ZenohOptions(config_path=str(rx)),
                            count,
                            hz,
                            warmup,
                        )
                        samples[name] += got
                        per_trial[name].append(percentiles_us(got))
    return {
        "payload": "layer message, G = 5 float32 (144 B)",
        "rate_hz": hz,
        "messages_per_trial": count,
        "warmup_dropped": warmup,
        "trials": trials,
        **{name: {"all": percentiles_us(s), "per_trial": per_trial[name]} for name, s in samples.items()},
    }


class Launched:
    """A launcher subprocess with its output collected by a thread."""

    def __init__(self, argv: list[str]) -> None:
        self.popen = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def line_with(self, needle: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.popen.poll() is None:
            for line in self.lines:
                if needle in line:
                    return line
            time.sleep(0.05)
        raise RuntimeError(f"no {needle!r} from {self.popen.args[1]}:\n" + "\n".join(self.lines[-20:]))


def run_learned(out: Path, scenario: Path, checkpoint: Path, split: bool, timeout_s: float) -> dict[str, Any]:
    argv = [sys.executable, str(ROOT / "launch" / "swarm.py"), "--out", str(out), "--quiet"]
    argv += ["--scenario", str(scenario), "--planner", "learned", "--checkpoint", str(checkpoint)]
    argv += ["--timeout", str(timeout_s)]
    if split:
        argv += ["--remote-agents", "b=8-15"]
    swarm = Launched(argv)
    host = None
    if split:
        words = swarm.line_with("remote host 'b'", 120).split()
        host = Launched(
            [
                sys.executable,
                str(ROOT / "launch" / "host.py"),
                "--connect",
                words[words.index("--connect") + 1],
            ]
            + ["--agents", "8-15", "--credentials", words[words.index("copy") + 1]]
            + ["--checkpoint", str(checkpoint), "--out", str(out / "host"), "--quiet"]
        )
    code = swarm.popen.wait(timeout=600)
    if host is not None:
        host.popen.wait(timeout=60)
    if code != 0:
        raise RuntimeError("swarm.py failed:\n" + "\n".join(swarm.lines[-20:]))
    result = json.loads(sorted(out.glob("*/result.json"))[-1].read_text())
    answers = result["answers"]
    fractions = [a["answered"] / max(1, a["asked"]) for a in answers.values()]
    stats = dict(result["measurements"]["agents"])
    if host is not None:
        stats.update(
            json.loads(sorted((out / "host").glob("*/host_result.json"))[-1].read_text())["agents_stats"]
        )
    latency = result["measurements"].get("plan_ms") or {}
    return {
        "split": "8 local + 8 behind a host router" if split else "16 behind one router",
        "answered_min": round(min(fractions), 3),
        "answered_mean": round(sum(fractions) / len(fractions), 3),
        "planning_ms_p50": latency.get("p50"),
        "planning_ms_p99": latency.get("p99"),
        "mean_neighbours": round(float(np.mean([s["mean_neighbours"] for s in stats.values()])), 2),
        "neighbour_wait_timeouts": int(sum(s["neighbour_wait_timeouts"] for s in stats.values())),
        "agents_with_stats": len(stats),
    }


def bench_learned(trials: int, timeout_s: float) -> dict[str, Any]:
    from agent.policy.checkpoint import save_checkpoint
    from agent.policy.config import default_config
    from agent.policy.model import PolicyNet

    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        shipped = ROOT / "models" / "forest-d10-n8.pt"
        checkpoint = (
            shipped
            if shipped.is_file()
            else save_checkpoint(
                tmp_path / "untrained.pt", PolicyNet(default_config()), meta={"trained": False}
            )
        )
        rows = [
            f"    - {{start: [0.0, {y:.1f}, {z:.1f}], goal: [30.0, {y:.1f}, {z:.1f}]}}"
            for y in (0.0, 1.5, 3.0, 4.5)
            for z in (2.0, 3.5, 5.0, 6.5)
        ]
        scenario = tmp_path / "grid.yaml"
        scenario.write_text(GRID_HEAD + "\n".join(rows) + "\n")
        for k in range(trials):
            for split in (False, True):
                runs.append(
                    run_learned(tmp_path / f"run-{k}-{int(split)}", scenario, checkpoint, split, timeout_s)
                )
    return {
        "planner": f"learned ({'the shipped model' if checkpoint == shipped else 'untrained checkpoint'})",
        "mode": "real time",
        "sim_s": timeout_s,
        "runs": runs,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/bench.py hosts", description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=("latency", "learned"), default=None)
    parser.add_argument("--trials", type=int, default=3, help="latency: trials per path (alternating)")
    parser.add_argument("--count", type=int, default=1200, help="latency: messages per trial")
    parser.add_argument("--hz", type=float, default=1000.0, help="latency: send rate")
    parser.add_argument("--learned-trials", type=int, default=1, help="learned: runs of each layout")
    parser.add_argument("--learned-sim-s", type=float, default=6.0, help="learned: sim seconds per run")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    out: dict[str, Any] = {}
    if args.only in (None, "latency"):
        out["latency"] = bench_latency(args.trials, args.count, args.hz)
    if args.only in (None, "learned"):
        out["learned"] = bench_learned(args.learned_trials, args.learned_sim_s)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    if "latency" in out:
        lat = out["latency"]
        print(
            f"layer message one-way, {lat['rate_hz']:g} Hz,"
            f" {lat['trials']} trials x {lat['messages_per_trial']}:"
        )
        for name in ("one_router", "two_routers"):
            a = lat[name]["all"]
            trials = ", ".join(f"{t['p50']:.0f}/{t['p99']:.0f}" for t in lat[name]["per_trial"])
            print(
                f"  {name:12s} p50 {a['p50']:7.1f} us  p99 {a['p99']:7.1f} us"
                f"  (n {a['n']}; trials p50/p99: {trials})"
            )
    if "learned" in out:
        print(f"16 agents, {out['learned']['planner']}, real time, {out['learned']['sim_s']:g} sim s:")
        for r in out["learned"]["runs"]:
            print(
                f"  {r['split']:34s} answered min {r['answered_min']:.0%} mean {r['answered_mean']:.0%}"
                f"  planning p50 {r['planning_ms_p50']} ms p99 {r['planning_ms_p99']} ms"
                f"  neighbours {r['mean_neighbours']}  waits timed out {r['neighbour_wait_timeouts']}"
            )
    return 0
