"""`python launch/bench.py faults`: measured fault figures through launch/swarm.py (real processes).

Sections (select with --only):

- `kill`: SIGKILL to neighbours dropping the agent. Runs of 8 direct-planner drones in parallel lanes
  (sim time) with `--kill-random 0.5@1:2.5`, one fault seed per run (4 kills a run); for each kill, the
  wall time from the launcher's SIGKILL (its `faults` entry) to each surviving agent logging the
  victim's departure from its graph (`peer_events`, via the liveliness token): per neighbour, and per
  kill the last neighbour to notice.
- `loss`: mission success with `--loss 0.1 --delay-ms 50` against a clean run on the same seeds
  (forest-d10-n8, sim time; `--planner expert` by default, or `learned`: the shipped model as swarm.py
  flies it). The faulty runs take a shorter `--tick-deadline` (default 1 s) so
  that a lost scan or trajectory costs one such wait instead of ten seconds; the clean runs keep the
  world's default (10 s), which they never reach.

One swarm at a time (the machine may be shared). Prints a table; `--json` prints the figures as JSON.

`python launch/bench.py faults study [...]` is the fault study instead (launch/benchmarks/fault_study.py):
success rates per scene, planner and fault condition, with intervals, a CSV that a rerun resumes, a plot.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from launch.paths import ROOT

SWARM = ROOT / "launch" / "swarm.py"


def lanes_scenario(n: int, half_length: float = 6.0, v_max: float = 3.5, timeout_s: float = 20.0) -> str:
    """A scenario of n drones in parallel lanes 2 m apart, alternating direction, no obstacles: no two
    drones ever come near each other, so every drone that keeps flying reaches its goal (even the
    direct planner, which avoids nothing)."""
    rows = []
    for i in range(n):
        y, x0 = 2.0 * i - (n - 1), -half_length if i % 2 == 0 else half_length
        rows.append(f"    - {{start: [{x0}, {y}, 2.0], goal: [{-x0}, {y}, 2.0]}}")
    lines = [
        "version: 1",
        f"name: lanes-{n}",
        "seed: 0",
        "dynamics: kinematic",
        f"limits: {{v_max: [{v_max}, {v_max}, {v_max}], a_max: [20.0, 20.0, 9.6], radius: 0.15,"
        " horizon: 1.0}",
        "sensing: {range: 4.0, rate_hz: 15, max_points: 1500}",
        f"timeout_s: {timeout_s}",
        "world: {generator: none}",
        "agents:",
        "  placement: explicit",
        "  explicit:",
        *rows,
    ]
    return "\n".join(lines) + "\n"


def run_swarm(out: Path, *args: str, timeout_s: float = 900.0) -> tuple[dict, float]:
    """One swarm.py run; returns its result document and the launcher's wall seconds."""
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.glob("*/result.json"))
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(SWARM), "--out", str(out), "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    wall = time.monotonic() - started
    new = sorted(set(out.glob("*/result.json")) - before)
    if proc.returncode != 0 or not new:
        raise RuntimeError(
            f"swarm.py {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
        )
    return json.loads(new[-1].read_text()), wall


def _percentiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=float)
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


def kill_to_drop(out: Path, runs: int, insecure: bool) -> dict:
    scenario = out / "lanes-8.yaml"
    scenario.parent.mkdir(parents=True, exist_ok=True)
    scenario.write_text(lanes_scenario(8))
    per_neighbour: list[float] = []
    per_kill: list[float] = []
    missed = 0
    for seed in range(runs):
        extra = ["--insecure"] if insecure else []
        result, _ = run_swarm(
            out / "kill",
            "--scenario",
            str(scenario),
            "--sim-time",
            "--kill-random",
            "0.5@1:2.5",
            "--fault-seed",
            str(seed),
            *extra,
        )
        kills = [f for f in result["faults"] if f["kind"] == "kill"]
        victims = {f["agent"] for f in kills}
        for f in kills:
            seen = []
            for agent, stats in result["measurements"]["agents"].items():
                if int(agent) in victims:
                    continue  # killed too: its stats died with it
                drops = [
                    e["wall"]
                    for e in stats["peer_events"]
                    if e["peer"] == f["agent"] and e["event"] == "dropped" and e["wall"] >= f["wall"]
                ]
                if drops:
                    seen.append(min(drops) - f["wall"])
                else:
                    missed += 1
            per_neighbour += seen
            if seen:
                per_kill.append(max(seen))
    return {
        "runs": runs,
        "kills": len(per_kill),
        "mode": "peer (--insecure)" if insecure else "client (secured)",
        "neighbour_drop_s": _percentiles(per_neighbour),
        "last_neighbour_drop_s": _percentiles(per_kill),
        "neighbours_that_never_dropped": missed,
    }


def loss_vs_clean(out: Path, seeds: list[int], tick_deadline: float, planner: str = "expert") -> dict:
    scenario = str(ROOT / "scenarios" / "forest-d10-n8.yaml")
    rows = []
    for seed in seeds:
        faulty = ["--loss", "0.1", "--delay-ms", "50", "--tick-deadline", str(tick_deadline)]
        for label, faults in (("clean", []), ("loss 0.1 + delay 50 ms", faulty)):
            common = ["--scenario", scenario, "--planner", planner, "--sim-time", "--seed", str(seed)]
            result, wall = run_swarm(out / "loss", *common, *faults)
            agents = result["agents"]
            answers = [a["answered"] / max(1, a["asked"]) for a in result["answers"].values()]
            rows.append(
                {
                    "seed": seed,
                    "faults": label,
                    "success": result["success"],
                    "reached": sum(a["reached"] for a in agents),
                    "collided": sum(a["collided"] for a in agents),
                    "n": len(agents),
                    "t_end": result["t_end"],
                    "mean_travel_time_s": result["mean_travel_time_s"],
                    "answered_mean": float(np.mean(answers)) if answers else None,
                    "wall_s": wall,
                }
            )
    summary = {}
    for label in ("clean", "loss 0.1 + delay 50 ms"):
        mine = [r for r in rows if r["faults"] == label]
        summary[label] = {
            "missions": len(mine),
            "successes": sum(r["success"] for r in mine),
            "reached": sum(r["reached"] for r in mine),
            "drones": sum(r["n"] for r in mine),
            "collided": sum(r["collided"] for r in mine),
        }
    return {
        "scenario": "forest-d10-n8",
        "planner": planner,
        "tick_deadline_s": tick_deadline,
        "seeds": seeds,
        "runs": rows,
        "summary": summary,
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from launch.benchmarks import fault_study

    if argv[:1] == ["study"]:
        return fault_study.main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="launch/bench.py faults",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="the study's options (launch/bench.py faults study --help):\n"
        + fault_study.build_parser().format_usage().removeprefix("usage: "),
    )
    parser.add_argument("--only", choices=("kill", "loss"), action="append", default=None)
    parser.add_argument("--kill-runs", type=int, default=5, help="runs of 4 kills each (default %(default)s)")
    parser.add_argument("--insecure", action="store_true", help="kill: peers instead of secured clients")
    parser.add_argument("--seeds", default="0,1,2", help="loss: comma-separated seeds (default %(default)s)")
    parser.add_argument(
        "--tick-deadline", type=float, default=1.0, help="loss: swarm.py --tick-deadline of the faulty runs"
    )
    parser.add_argument(
        "--out", default=None, help="keep the runs under this folder (default: a temporary one)"
    )
    parser.add_argument("--planner", choices=("expert", "learned"), default="expert", help="loss: who flies")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    sections = args.only or ["kill", "loss"]
    figures: dict = {}
    with tempfile.TemporaryDirectory(prefix="fault-bench-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        if "kill" in sections:
            figures["kill"] = kill_to_drop(out, args.kill_runs, args.insecure)
        if "loss" in sections:
            seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
            figures["loss"] = loss_vs_clean(out, seeds, args.tick_deadline, args.planner)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    if "kill" in figures:
        k = figures["kill"]
        print(f"SIGKILL -> neighbours drop the agent ({k['kills']} kills in {k['runs']} runs, {k['mode']}):")
        for name in ("neighbour_drop_s", "last_neighbour_drop_s"):
            p = k[name]
            if p:
                ms = {q: f"{p[q] * 1e3:.1f} ms" for q in ("p50", "p99", "max")}
                print(f"  {name}: p50 {ms['p50']}, p99 {ms['p99']}, max {ms['max']} (n={p['n']})")
        print(f"  neighbours that never dropped a killed agent: {k['neighbours_that_never_dropped']}")
    if "loss" in figures:
        f = figures["loss"]
        print(
            f"{f['planner']}, {f['scenario']}, sim time, seeds {f['seeds']} (faulty runs: --tick-deadline"
            f" {f['tick_deadline_s']} s):"
        )
        for r in f["runs"]:
            print(
                f"  seed {r['seed']} {r['faults']:>22}: {'SUCCESS' if r['success'] else 'failure'}"
                f" {r['reached']}/{r['n']} reached, {r['collided']} collided, t_end {r['t_end']:.2f} s,"
                f" answered {r['answered_mean']:.0%}, wall {r['wall_s']:.0f} s"
            )
        for label, s in f["summary"].items():
            print(
                f"  {label}: {s['successes']}/{s['missions']} missions, {s['reached']}/{s['drones']} drones"
                f" reached, {s['collided']} collided"
            )
    return 0
