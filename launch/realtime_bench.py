"""`python launch/realtime_bench.py --compare record|security [--n 16] [--planners direct,learned]`: what
an option of the default run costs in real time.

The default swarm (real time, the default scene) flown without and with the option, alternating,
`--trials` times per planner, one swarm at a time. `record`: `--no-record` against `--record` (for a
recorded run also its size, message count, and whether the recording's counts equal the result file's,
comms/README.md "Recordings"). `security`: `--insecure` (peers, no access control) against the default
secured run (clients of the router, ACL). Per run: the scan ticks answered in time (min and mean over
agents), planning latency p50/p99, the world's LiDAR round p99, the launcher's wall time. Prints a line per
run and the with/without ratios; `--json` prints the figures. Run it on a quiet machine: the two cores
are the resource being measured.
"""

from __future__ import annotations

if __package__ in (None, ""):  # run as a file: make the project importable without installing it
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from comms.recording import read_recording
from launch.fault_bench import run_swarm

# Per comparison: the flags of the run without the option, and of the run with it.
COMPARISONS = {
    "record": (("--no-record",), ("--record",)),
    "security": (("--insecure", "--no-record"), ("--no-record",)),
}


def one_run(out: Path, n: int, planner: str, flags: tuple[str, ...], timeout_s: float) -> dict[str, Any]:
    record = "--record" in flags
    common = ["--n", str(n), "--planner", planner, "--timeout", str(timeout_s)]
    result, wall = run_swarm(out, *common, *flags)
    answers = [a["answered"] / max(1, a["asked"]) for a in result["answers"].values()]
    m = result["measurements"]
    row: dict[str, Any] = {
        "planner": planner,
        "flags": " ".join(flags),
        "with": None,  # set by the caller
        "answered_min": min(answers),
        "answered_mean": float(np.mean(answers)),
        "plan_p50_ms": (m.get("planning_latency_ms") or {}).get("p50"),
        "plan_p99_ms": (m.get("planning_latency_ms") or {}).get("p99"),
        "lidar_p99_ms": (m.get("lidar_round_ms") or {}).get("p99"),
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/realtime_bench.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--compare", choices=sorted(COMPARISONS), required=True)
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--planners", default="direct,learned")
    parser.add_argument("--trials", type=int, default=2, help="pairs (without, with) per planner")
    parser.add_argument("--timeout", type=float, default=20.0, help="mission timeout, sim s (default 20)")
    parser.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    without, with_option = COMPARISONS[args.compare]
    with tempfile.TemporaryDirectory(prefix="realtime-bench-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        for planner in [p.strip() for p in args.planners.split(",") if p.strip()]:
            for trial in range(args.trials):
                for on, flags in ((False, without), (True, with_option)):
                    run_out = out / f"{args.compare}-{planner}-{trial}-{'with' if on else 'without'}"
                    row = one_run(run_out, args.n, planner, flags, args.timeout)
                    row["with"] = on
                    rows.append(row)
                    if not args.json:
                        print(_line(row), flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for planner in dict.fromkeys(r["planner"] for r in rows):
        off = [r for r in rows if r["planner"] == planner and not r["with"]]
        on = [r for r in rows if r["planner"] == planner and r["with"]]
        for key in ("answered_mean", "plan_p50_ms", "lidar_p99_ms"):
            a = np.mean([r[key] for r in off if r[key] is not None])
            b = np.mean([r[key] for r in on if r[key] is not None])
            print(
                f"{planner}: {key} without {a:.3g} ({' '.join(without)}), with {b:.3g}"
                f" ({' '.join(with_option)}): ratio {b / a:.2f}"
            )
    return 0


def _line(r: dict[str, Any]) -> str:
    def ms(key: str) -> float:
        return float("nan") if r[key] is None else r[key]

    text = (
        f"{r['planner']:>8} {r['flags']:>22}: answered min"
        f" {r['answered_min']:.0%} mean {r['answered_mean']:.0%}, plan p50 {ms('plan_p50_ms'):.2f}"
        f" p99 {ms('plan_p99_ms'):.1f} ms, LiDAR p99 {ms('lidar_p99_ms'):.1f} ms,"
        f" reached {r['reached']}/{r['n']} by {r['t_end']:.1f} s, wall {r['wall_s']:.0f} s"
    )
    if "recording_mb" in r:
        mismatches = "" if r["counts_equal"] else f" {r['count_mismatches']}"
        text += (
            f"; run.mcap {r['recording_mb']:.1f} MB, {r['recording_messages']} messages, counts equal the"
            f" result file's: {r['counts_equal']}{mismatches}"
        )
    return text


if __name__ == "__main__":
    sys.exit(main())
