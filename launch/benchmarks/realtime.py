"""`python launch/bench.py realtime --compare
record|security|routes|guide|guide4|qp|nice|layers|slots|foxglove [--n 16] [--planners direct,learned]`:
what an option of the default run costs in real time.

The default swarm (real time, the default scene) flown without and with the option, alternating,
`--trials` times per planner, one swarm at a time. `record`: `--no-record` against `--record` (for a
recorded run also its size, message count, and whether the recording's counts equal the result file's,
docs/recordings.md). `security`: `--insecure` (peers, no access control) against the default
secured run (clients of the router, ACL). `routes`: `--layer-routes all` (every agent hears every drone's
layers) against the default per-neighbour routes (comms/layer_routes.py).
`guide`: `--guide-every 1` (the scan guide's route searched every tick) against the default (the learned
planner's route on one tick in two in real time); `guide4`: the default against `--guide-every 4`.
`qp`: `--qp proxqp` against the default (the learned planner's projection by DAQP in real time,
agent/projection_daqp.py). `nice`: `--agent-nice 0` (agents at the world's CPU priority) against the
default (below it in real time). `layers`: `--gnn-layers torch` against the default (numpy in real time).
`slots`: `--plan-slots off` (every agent plans as its scan comes) against the default plan slots.
`foxglove`: the default against `--foxglove 0` (the live Foxglove server, launch/foxglove_live.py, on a
free port, with no app connected: it subscribes and keeps its state, and builds messages only for
channels a client subscribed to).
`--n 8,16,24,32` sweeps the swarm size. Per run: the scan ticks answered in time (min and mean over
agents), planning latency p50/p99, deliveries per agent per second, CPU seconds per agent per second, the
world's CPU share and LiDAR round p99, how old the flown trajectories were (ticks), drones reached and
collided, the launcher's wall time. Prints a line per run and the
with/without ratios; `--json` prints the figures. Run it on a quiet machine: the two cores are the
resource being measured.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agent.planners.settings import REFERENCE_GNN_LAYERS, REFERENCE_GUIDE_EVERY, REFERENCE_QP
from comms.recording import read_recording
from launch.benchmarks.faults import run_swarm
from launch.run.summary import stage_cpu_means

# Per comparison: the flags of the run without the option, and of the run with it.
COMPARISONS = {
    "record": (("--no-record",), ("--record",)),
    "security": (("--insecure", "--no-record"), ("--no-record",)),
    "routes": (("--layer-routes", "all", "--no-record"), ("--no-record",)),
    # The scan guide's route searched every tick (sim time's setting) against the real-time default, one
    # tick in 2 (agent/planners/settings.py REAL_TIME_GUIDE_EVERY; ScanGuideConfig.route_every); guide4:
    # the default against one tick in 4.
    "guide": (("--guide-every", str(REFERENCE_GUIDE_EVERY), "--no-record"), ("--no-record",)),
    "guide4": (("--no-record",), ("--guide-every", "4", "--no-record")),
    # The projection solved by ProxQP against the real-time default, DAQP (REAL_TIME_QP).
    "qp": (("--qp", REFERENCE_QP, "--no-record"), ("--no-record",)),
    # The GNN layers in torch against the real-time default, numpy (REAL_TIME_GNN_LAYERS).
    "layers": (("--gnn-layers", REFERENCE_GNN_LAYERS, "--no-record"), ("--no-record",)),
    # Agents at the world's CPU priority against the real-time default below it (REAL_TIME_AGENT_NICE).
    "nice": (("--agent-nice", "0", "--no-record"), ("--no-record",)),
    # Every agent planning when its scan comes against the real-time default, plan slots
    # (REAL_TIME_PLAN_SLOTS, agent/plan_slots.py).
    "slots": (("--plan-slots", "off", "--no-record"), ("--no-record",)),
    # The live Foxglove server (one more subscribing process) against none; port 0: any free one.
    "foxglove": (("--no-record",), ("--foxglove", "0", "--no-record")),
}


def one_run(out: Path, n: int, planner: str, flags: tuple[str, ...], timeout_s: float) -> dict[str, Any]:
    record = "--record" in flags
    common = ["--n", str(n), "--planner", planner, "--timeout", str(timeout_s)]
    result, wall = run_swarm(out, *common, *flags)
    answers = [a["answered"] / max(1, a["asked"]) for a in result["answers"].values()]
    m = result["measurements"]
    agents = [a for a in m.get("agents", {}).values() if a.get("wall_s")]
    row: dict[str, Any] = {
        "planner": planner,
        "flags": " ".join(flags),
        "with": None,  # set by the caller
        "answered_min": min(answers),
        "answered_mean": float(np.mean(answers)),
        "plan_p50_ms": (m.get("plan_ms") or {}).get("p50"),
        "plan_p99_ms": (m.get("plan_ms") or {}).get("p99"),
        "lidar_p99_ms": (m.get("lidar_round_ms") or {}).get("p99"),
        # How many ticks older than the tick flown the taken trajectories' scans were, on average.
        "commit_age_ticks": (m.get("commit_age_ticks") or {}).get("mean"),
        "collided": sum(a["collided"] for a in result["agents"]),
        "mean_travel_time_s": result["mean_travel_time_s"],
        # Per agent process: messages decoded and handed on per second, and CPU seconds per second.
        "deliveries_per_agent_s": _mean([a["messages"]["received"] / a["wall_s"] for a in agents]),
        "cpu_per_agent": _mean([a["cpu_s"] / a["wall_s"] for a in agents if "cpu_s" in a]),
        # A plan's own CPU (the planning thread's), beside plan_p50_ms (wall): the rest is waiting.
        "plan_cpu_ms": _mean([a["plan_cpu_ms"]["mean"] for a in agents if "plan_cpu_ms" in a]),
        "stage_cpu_ms": stage_cpu_means(agents),
        "world_cpu": m["cpu_s"] / m["wall_s"] if m.get("cpu_s") and m.get("wall_s") else None,
        "reached": sum(a["reached"] for a in result["agents"]),
        "n": len(result["agents"]),
        "t_end": result["t_end"],
        "wall_s": wall,
    }
    if record:
        run_dir = sorted(out.glob("*/result.json"))[-1].parent
        recording = read_recording(run_dir / m["recording"]["file"])
        compared = recording.against_result(result)
        row.update(
            recording_mb=(run_dir / m["recording"]["file"]).stat().st_size / 1e6,
            recording_messages=len(recording.messages),
            counts_equal=all(a == b for a, b in compared.values()),
            count_mismatches={k: v for k, v in compared.items() if v[0] != v[1]},
        )
    return row


# The figures whose with/without ratios close the report.
SUMMARY_KEYS = (
    "answered_mean",
    "plan_p50_ms",
    "plan_cpu_ms",
    "deliveries_per_agent_s",
    "cpu_per_agent",
    "lidar_p99_ms",
    "commit_age_ticks",
)


def compare(
    kind: str,
    sizes: list[int],
    planners: list[str],
    trials: int,
    timeout_s: float,
    out: Path | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """For each size and planner, `trials` pairs of runs without and with the option of `kind`
    (COMPARISONS), alternating; one row per run (one_run's figures and `with`)."""
    without, with_option = COMPARISONS[kind]
    rows = []
    with tempfile.TemporaryDirectory(prefix="realtime-bench-") as tmp:
        root = out or Path(tmp)
        for n in sizes:
            for planner in planners:
                for trial in range(trials):
                    for on, flags in ((False, without), (True, with_option)):
                        side = "with" if on else "without"
                        row = one_run(
                            root / f"{kind}-n{n}-{planner}-{trial}-{side}", n, planner, flags, timeout_s
                        )
                        row["with"] = on
                        rows.append(row)
                        if on_row is not None:
                            on_row(row)
    return rows


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/bench.py realtime",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--compare", choices=sorted(COMPARISONS), required=True)
    parser.add_argument("--n", default="16", help="swarm size, or sizes: 8,16,24,32")
    parser.add_argument("--planners", default="direct,learned")
    parser.add_argument("--trials", type=int, default=2, help="pairs (without, with) per planner")
    parser.add_argument("--timeout", type=float, default=20.0, help="mission timeout, sim s (default 20)")
    parser.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    without, with_option = COMPARISONS[args.compare]
    try:
        sizes = [int(n) for n in args.n.split(",")]
    except ValueError:
        parser.error(f"--n takes a swarm size or a comma-separated list of them, got {args.n!r}")
    rows = compare(
        args.compare,
        sizes,
        [p.strip() for p in args.planners.split(",") if p.strip()],
        args.trials,
        args.timeout,
        Path(args.out) if args.out else None,
        on_row=None if args.json else lambda row: print(_line(row), flush=True),
    )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for n, planner in dict.fromkeys((r["n"], r["planner"]) for r in rows):
        off = [r for r in rows if r["planner"] == planner and r["n"] == n and not r["with"]]
        on = [r for r in rows if r["planner"] == planner and r["n"] == n and r["with"]]
        for key in SUMMARY_KEYS:
            a = np.mean([r[key] for r in off if r[key] is not None] or [np.nan])
            b = np.mean([r[key] for r in on if r[key] is not None] or [np.nan])
            print(
                f"N={n} {planner}: {key} without {a:.3g} ({' '.join(without)}), with {b:.3g}"
                f" ({' '.join(with_option)}): ratio {b / a:.2f}"
            )
    return 0


def _line(r: dict[str, Any]) -> str:
    def ms(key: str) -> float:
        return float("nan") if r[key] is None else r[key]

    text = (
        f"N={r['n']} {r['planner']:>8} {r['flags']:>22}: answered min"
        f" {r['answered_min']:.0%} mean {r['answered_mean']:.0%}, plan p50 {ms('plan_p50_ms'):.2f}"
        f" p99 {ms('plan_p99_ms'):.1f} ms, deliveries {ms('deliveries_per_agent_s'):.0f}/agent/s,"
        f" CPU {ms('cpu_per_agent'):.2f}/agent, world CPU {ms('world_cpu'):.2f},"
        f" LiDAR p99 {ms('lidar_p99_ms'):.1f} ms, trajectories {ms('commit_age_ticks'):.2f} ticks old,"
        f" reached {r['reached']}/{r['n']} ({r['collided']} collided) by {r['t_end']:.1f} s,"
        f" wall {r['wall_s']:.0f} s"
    )
    if "recording_mb" in r:
        mismatches = "" if r["counts_equal"] else f" {r['count_mismatches']}"
        text += (
            f"; run.mcap {r['recording_mb']:.1f} MB, {r['recording_messages']} messages, counts equal the"
            f" result file's: {r['counts_equal']}{mismatches}"
        )
    return text
