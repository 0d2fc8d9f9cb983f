"""`python launch/bench.py faults study`: mission success under faults, a grid flown through the real
processes (launch/swarm.py, one swarm at a time).

The grid: scenes x seeds x planners x conditions. Scenes `forest` (scenarios/forest-d10-n8.yaml, test
seeds 0-19: the shipped model was trained on 400-415 and selected on 200-203) and `corridor`
(scenarios/corridor-d10-n8.yaml, the closed corridor's test seeds 1000-1009), or a scenario file (its
seeds then given with --seeds); planners `learned` (the shipped model, as swarm.py flies it) and
`expert`; the conditions of CONDITIONS, each in the clock it is meaningful in (docs/faults.md, "The
fault study").

OUT gets `missions.csv` (one row per mission, appended as each ends: a rerun skips the missions already
there), `summary.csv` (per scene, planner and condition: success and drones-reached rates with 95 %
Wilson intervals, and their difference against the clean condition of the same clock on the same
seeds), `success.png` (success rate per condition, one panel per scene) and `runs/` (each mission's
run folder, its result.json and the launcher's log).

Success here is the world's (every drone reached, none collided) except that a drone a process fault
took out (killed, or hung past its liveliness lease, so the world lost it) is excused: it cannot
arrive, so the world's own `success` (kept as `world_success`) is false on every kill and hang mission.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from comms.ranges import format_ranges, parse_ranges
from launch.evaluation.study import wilson_interval
from launch.paths import ROOT

SWARM = ROOT / "launch" / "swarm.py"

SCENES = {  # name -> (scenario file, default seeds)
    "forest": ("scenarios/forest-d10-n8.yaml", tuple(range(20))),
    "corridor": ("scenarios/corridor-d10-n8.yaml", tuple(range(1000, 1010))),
}
PLANNERS = ("learned", "expert", "direct")  # direct: the runtime's test planner (tests, smoke runs)
DEFAULT_PLANNERS = ("learned", "expert")

# A sim-time run under message loss waits this long (wall) for a lost scan or trajectory before the
# world flies the agent's previous plan (swarm.py --tick-deadline; the world's default is 10 s).
LOSS_TICK_DEADLINE_S = 1.0
PARTITION_AT_S, PARTITION_FOR_S = 2.0, 2.0
STOP_AT_S, STOP_FOR_S = 2.0, 3.0
KILL_FRACTION = 0.25


def _halves(n: int) -> str:
    """`0-3/4-7` for n = 8: the first half of the swarm against the rest."""
    half = max(1, n // 2)
    return f"{format_ranges(range(half))}/{format_ranges(range(half, n))}"


@dataclass(frozen=True)
class FaultCondition:
    """One fault condition: swarm.py flags (from the run's n and seed), the clock it runs in by
    default, and the tick deadline it takes in sim time (None: the world's default)."""

    name: str
    what: str
    clock: str  # "sim" or "real"
    flags: Callable[[int, int], list[str]]
    sim_tick_deadline_s: float | None = None
    baseline: bool = False  # a clean condition: what the others of its clock are compared with

    def argv(self, n: int, seed: int) -> list[str]:
        return self.flags(n, seed)


DELAY = ["--delay-ms", "50", "--jitter-ms", "20"]
CONDITIONS = {
    c.name: c
    for c in (
        FaultCondition("clean", "no fault", "sim", lambda n, s: [], baseline=True),
        FaultCondition(
            "clean-rt",
            "no fault, real time: the baseline of the real-time conditions",
            "real",
            lambda n, s: [],
            baseline=True,
        ),
        FaultCondition("delay", "every message 50 ms + U(0, 20) ms late", "real", lambda n, s: list(DELAY)),
        FaultCondition(
            "loss",
            "10 % of the messages lost (Bernoulli)",
            "sim",
            lambda n, s: ["--loss", "0.1"],
            sim_tick_deadline_s=LOSS_TICK_DEADLINE_S,
        ),
        FaultCondition(
            "delay-loss",
            "the delay and the loss together",
            "real",
            lambda n, s: [*DELAY, "--loss", "0.1"],
            sim_tick_deadline_s=LOSS_TICK_DEADLINE_S,
        ),
        FaultCondition(
            "partition",
            f"half the swarm cut off from the other half for {PARTITION_FOR_S:g} s",
            "sim",
            lambda n, s: ["--partition", f"{_halves(n)}@{PARTITION_AT_S:g}:{PARTITION_FOR_S:g}"],
        ),
        FaultCondition(
            "kill",
            f"{KILL_FRACTION:.0%} of the agents SIGKILLed at seeded times in 1-5 s",
            "sim",
            lambda n, s: ["--kill-random", f"{KILL_FRACTION:g}"],
        ),
        FaultCondition(
            "stop",
            f"one agent (seed mod n) SIGSTOPped at {STOP_AT_S:g} s for {STOP_FOR_S:g} s wall",
            "sim",
            lambda n, s: ["--stop", f"{s % n}@{STOP_AT_S:g}:{STOP_FOR_S:g}"],
        ),
    )
}

FIELDS = [
    "scene", "seed", "planner", "condition", "clock", "tick_deadline_s", "n", "success", "world_success",
    "reached", "taken_out", "collided", "travel_time_s", "t_end_s", "answered", "wall_s", "run_dir",
    "flags",
]  # fmt: skip
KEY = ("scene", "seed", "planner", "condition", "clock")
SUMMARY_FIELDS = [
    "scene", "planner", "condition", "clock", "missions", "successes", "success_rate", "success_lo95",
    "success_hi95", "drones", "reached", "reached_rate", "reached_lo95", "reached_hi95", "baseline",
    "paired_missions", "success_diff_vs_clean", "reached_diff_vs_clean", "collided", "travel_time_mean_s",
    "wall_mean_s",
]  # fmt: skip


class FaultStudyError(ValueError):
    """The study cannot run as asked (an unknown scene or condition, a clash in the --out folder)."""


# --- the grid --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scene:
    name: str
    path: str
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class Mission:
    scene: Scene
    seed: int
    planner: str
    condition: FaultCondition
    clock: str
    n: int | None  # None: the scene's

    @property
    def key(self) -> tuple[str, str, str, str, str]:
        return (self.scene.name, str(self.seed), self.planner, self.condition.name, self.clock)

    @property
    def tick_deadline_s(self) -> float | None:
        return self.condition.sim_tick_deadline_s if self.clock == "sim" else None

    def describe(self) -> str:
        return f"{self.scene.name} seed {self.seed} {self.planner} {self.condition.name} ({self.clock} time)"

    def swarm_args(self, n: int, timeout_s: float | None = None, record: bool = False) -> list[str]:
        argv = ["--scenario", self.scene.path, "--seed", str(self.seed), "--planner", self.planner]
        if self.n is not None:
            argv += ["--n", str(self.n)]
        if self.clock == "sim":
            argv.append("--sim-time")
            if self.tick_deadline_s is not None:
                argv += ["--tick-deadline", f"{self.tick_deadline_s:g}"]
        if timeout_s is not None:
            argv += ["--timeout", f"{timeout_s:g}"]
        argv.append("--record" if record else "--no-record")
        return argv + self.condition.argv(n, self.seed)


def parse_scenes(text: str) -> list[Scene]:
    out = []
    for word in (w.strip() for w in text.split(",")):
        if not word:
            continue
        if word in SCENES:
            path, seeds = SCENES[word]
            out.append(Scene(word, path, seeds))
        elif word.endswith((".yaml", ".yml")) and Path(word).is_file():
            out.append(Scene(Path(word).stem, str(Path(word).resolve()), ()))
        else:
            raise FaultStudyError(f"--scenes: {word!r} is neither {' nor '.join(SCENES)} nor a scenario file")
    if not out:
        raise FaultStudyError("--scenes names no scene")
    return out


def apply_seeds(scenes: list[Scene], specs: Sequence[str]) -> list[Scene]:
    """--seeds 0-3 (every scene) or --seeds corridor=1000-1002 (that scene), repeatable."""
    seeds = {s.name: s.seeds for s in scenes}
    for spec in specs:
        name, _, text = spec.rpartition("=")
        try:
            values = parse_ranges(text, "--seeds")
        except ValueError as e:
            raise FaultStudyError(str(e)) from None
        if name and name not in seeds:
            raise FaultStudyError(f"--seeds {spec}: no scene {name!r} among {', '.join(seeds)}")
        for scene in seeds if not name else [name]:
            seeds[scene] = values
    out = [Scene(s.name, s.path, seeds[s.name]) for s in scenes]
    for s in out:
        if not s.seeds:
            raise FaultStudyError(f"scene {s.name} ({s.path}) has no default seeds: give --seeds")
    return out


def parse_names(text: str, known: Sequence[str], what: str) -> list[str]:
    names = [w.strip() for w in text.split(",") if w.strip()]
    bad = [w for w in names if w not in known]
    if bad or not names:
        raise FaultStudyError(f"{what}: unknown {', '.join(bad) or '(none)'}; choose from {', '.join(known)}")
    return list(dict.fromkeys(names))


def plan_missions(
    scenes: Sequence[Scene],
    planners: Sequence[str],
    conditions: Sequence[str],
    clock: str = "auto",
    n: int | None = None,
) -> list[Mission]:
    """Scene by scene, seed by seed, every planner under every condition (so a study cut short still
    has complete comparisons for the seeds it flew)."""
    out = []
    for scene in scenes:
        for seed in scene.seeds:
            for planner in planners:
                for name in conditions:
                    condition = CONDITIONS[name]
                    out.append(
                        Mission(
                            scene, seed, planner, condition, condition.clock if clock == "auto" else clock, n
                        )
                    )
    return out


# --- one mission -----------------------------------------------------------------------------------


def mission_dir(out_dir: Path, mission: Mission) -> Path:
    m = mission
    return out_dir / "runs" / m.scene.name / m.planner / f"{m.condition.name}-{m.clock}" / f"seed-{m.seed}"


def fly(
    mission: Mission,
    out_dir: Path,
    timeout_s: float | None = None,
    record: bool = False,
    wall_limit_s: float = 3600.0,
) -> dict[str, Any]:
    """One mission through launch/swarm.py; its CSV row. The launcher's output goes to swarm.log in the
    mission's folder. RuntimeError when swarm.py fails or runs past `wall_limit_s` (then it is sent
    SIGINT, which stops its children, and SIGKILL if it does not exit)."""
    folder = mission_dir(out_dir, mission)
    folder.mkdir(parents=True, exist_ok=True)
    n = mission.n if mission.n is not None else scenario_n(mission.scene.path)
    argv = mission.swarm_args(n, timeout_s, record)
    before = set(folder.glob("*/result.json"))
    started = time.monotonic()
    with (folder / "swarm.log").open("a") as log:
        log.write(f"$ {Path(sys.executable).name} launch/swarm.py {' '.join(argv)}\n")
        log.flush()
        proc = subprocess.Popen(
            [sys.executable, str(SWARM), "--out", str(folder), "--quiet", *argv],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
        try:
            code = proc.wait(timeout=wall_limit_s)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)  # swarm.py stops every child on Ctrl-C
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise RuntimeError(
                f"{mission.describe()}: past {wall_limit_s:g} s wall; log {folder / 'swarm.log'}"
            ) from None
    wall = time.monotonic() - started
    new = sorted(set(folder.glob("*/result.json")) - before, key=lambda p: p.stat().st_mtime)
    if code != 0 or not new:
        tail = (folder / "swarm.log").read_text(errors="replace").splitlines()[-8:]
        raise RuntimeError(f"{mission.describe()}: swarm.py exited {code}:\n  " + "\n  ".join(tail))
    result = json.loads(new[-1].read_text())
    return mission_row(mission, result, wall, new[-1].parent.relative_to(out_dir), argv)


def scenario_n(path: str) -> int:
    """The scenario file's drone count (agents.count, else its explicit list), read from the YAML alone."""
    import yaml

    agents = yaml.safe_load((ROOT / path).read_text())["agents"]
    return int(agents.get("count") or len(agents.get("explicit") or ()))


def outcome(result: dict[str, Any]) -> dict[str, Any]:
    """Success with the drones a process fault took out excused (module docstring), and the counts."""
    agents = result["agents"]
    faulted = {
        int(f["agent"])
        for f in result.get("faults", [])
        if f.get("kind") in ("kill", "stop") and f.get("agent") is not None
    }
    out_ids = {a["id"] for a in agents if a["id"] in faulted and not a["reached"]}
    collided = sum(bool(a["collided"]) for a in agents)
    asked = sum(a.get("asked", 0) for a in result.get("answers", {}).values())
    answered = sum(a.get("answered", 0) for a in result.get("answers", {}).values())
    return {
        "n": len(agents),
        "success": collided == 0 and all(a["reached"] for a in agents if a["id"] not in out_ids),
        "world_success": bool(result["success"]),
        "reached": sum(bool(a["reached"]) for a in agents),
        "taken_out": len(out_ids),
        "collided": collided,
        "travel_time_s": result.get("mean_travel_time_s"),
        "t_end_s": result.get("t_end"),
        "answered": answered / asked if asked else None,
    }


def mission_row(
    mission: Mission, result: dict[str, Any], wall_s: float, run_dir: Path, argv: Sequence[str]
) -> dict[str, Any]:
    row = dict(zip(KEY, mission.key, strict=True))
    row["seed"] = mission.seed
    row["tick_deadline_s"] = mission.tick_deadline_s
    row.update(outcome(result))
    row["wall_s"] = round(wall_s, 2)
    row["run_dir"] = str(run_dir)
    row["flags"] = " ".join(argv)
    return row


# --- missions.csv ----------------------------------------------------------------------------------


def _typed(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(row)
    for k in ("seed", "n", "reached", "taken_out", "collided"):
        out[k] = int(row[k])
    for k in ("success", "world_success"):
        out[k] = row[k] == "True"
    for k in ("tick_deadline_s", "travel_time_s", "t_end_s", "answered", "wall_s"):
        out[k] = float(row[k]) if row[k] not in ("", "None") else None
    return out


def read_rows(csv_path: Path) -> list[dict[str, Any]]:
    """The missions already in `csv_path`, typed. A last line cut off mid-write (the study killed) is
    dropped (that mission is flown again); a file with other columns is refused."""
    if not csv_path.exists() or csv_path.stat().st_size == 0:
        return []
    text = csv_path.read_text()
    if not text.endswith("\n"):
        kept = text[: text.rfind("\n") + 1]
        print(f"fault study: dropping a cut-off last row of {csv_path.name}", file=sys.stderr)
        csv_path.write_text(kept)
        text = kept
    reader = csv.DictReader(text.splitlines())
    if reader.fieldnames != FIELDS:
        raise FaultStudyError(f"{csv_path} has other columns ({reader.fieldnames}); use another --out")
    return [_typed(r) for r in reader]


def append_row(csv_path: Path, row: dict[str, Any]) -> None:
    new = not csv_path.exists() or csv_path.stat().st_size == 0
    with csv_path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        if new:
            writer.writeheader()
        writer.writerow({k: row.get(k) for k in FIELDS})
        f.flush()
        os.fsync(f.fileno())


def row_key(row: dict[str, Any]) -> tuple[str, str, str, str, str]:
    return (row["scene"], str(row["seed"]), row["planner"], row["condition"], row["clock"])


def pending(missions: Sequence[Mission], rows: Sequence[dict[str, Any]]) -> list[Mission]:
    done = {row_key(r) for r in rows}
    return [m for m in missions if m.key not in done]


# --- summary ---------------------------------------------------------------------------------------


def _rate(k: int, n: int) -> tuple[float, float, float]:
    lo, hi = wilson_interval(k, n)
    return (k / n if n else math.nan), lo, hi


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (scene, planner, condition, clock), in the order first met. The drones-reached rate
    counts the drones the faults left flying (n - taken_out); its interval treats them as independent
    trials, which drones of one mission are not (it is narrower than the truth). The differences are
    against the clean condition of the same clock, scene and planner, on the seeds both have."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["planner"], r["condition"], r["clock"]), []).append(r)
    baselines = {name for name, c in CONDITIONS.items() if c.baseline}
    out = []
    for (scene, planner, condition, clock), group in groups.items():
        successes = sum(r["success"] for r in group)
        drones = sum(r["n"] - r["taken_out"] for r in group)
        reached = sum(min(r["reached"], r["n"] - r["taken_out"]) for r in group)
        s_rate, s_lo, s_hi = _rate(successes, len(group))
        r_rate, r_lo, r_hi = _rate(reached, drones)
        times = [r["travel_time_s"] for r in group if r["travel_time_s"] is not None]
        line: dict[str, Any] = {
            "scene": scene, "planner": planner, "condition": condition, "clock": clock,
            "missions": len(group), "successes": successes, "success_rate": s_rate, "success_lo95": s_lo,
            "success_hi95": s_hi, "drones": drones, "reached": reached, "reached_rate": r_rate,
            "reached_lo95": r_lo, "reached_hi95": r_hi, "baseline": None, "paired_missions": None,
            "success_diff_vs_clean": None, "reached_diff_vs_clean": None,
            "collided": sum(r["collided"] for r in group),
            "travel_time_mean_s": sum(times) / len(times) if times else None,
            "wall_mean_s": sum(r["wall_s"] for r in group) / len(group),
        }  # fmt: skip
        base = next(
            (
                g
                for (sc, pl, cond, cl), g in groups.items()
                if (sc, pl, cl) == (scene, planner, clock) and cond in baselines
            ),
            None,
        )
        if base is not None:
            base_by_seed = {r["seed"]: r for r in base}
            paired = [r for r in group if r["seed"] in base_by_seed]
            if paired:
                mine_b = [base_by_seed[r["seed"]] for r in paired]
                line["baseline"] = mine_b[0]["condition"]
                line["paired_missions"] = len(paired)
                line["success_diff_vs_clean"] = (
                    sum(r["success"] for r in paired) - sum(b["success"] for b in mine_b)
                ) / len(paired)
                line["reached_diff_vs_clean"] = _reached_rate(paired) - _reached_rate(mine_b)
        out.append(line)
    return out


def _reached_rate(rows: Sequence[dict[str, Any]]) -> float:
    drones = sum(r["n"] - r["taken_out"] for r in rows)
    return sum(min(r["reached"], r["n"] - r["taken_out"]) for r in rows) / drones if drones else math.nan


def write_summary(summary: Sequence[dict[str, Any]], path: Path) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for line in summary:
            writer.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in line.items()})
    return path


def plot(summary: Sequence[dict[str, Any]], path: Path) -> Path:
    """Success rate with its 95 % interval per condition, the planners side by side, a panel a scene."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scenes = list(dict.fromkeys(s["scene"] for s in summary))
    planners = list(dict.fromkeys(s["planner"] for s in summary))
    columns = list(dict.fromkeys((s["condition"], s["clock"]) for s in summary))
    order = {name: i for i, name in enumerate(CONDITIONS)}
    columns.sort(key=lambda c: (order.get(c[0], len(order)), c[1]))
    fig = Figure(figsize=(max(5.0, 1.1 * len(columns) * len(scenes)), 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(scenes), sharey=True, squeeze=False)[0]
    width = 0.7 / max(1, len(planners))
    for ax, scene in zip(axes, scenes, strict=True):
        for j, planner in enumerate(planners):
            xs, ys, lo, hi = [], [], [], []
            for i, col in enumerate(columns):
                line = next(
                    (
                        s
                        for s in summary
                        if (s["scene"], s["planner"], s["condition"], s["clock"]) == (scene, planner, *col)
                    ),
                    None,
                )
                if line is None:
                    continue
                xs.append(i + (j - (len(planners) - 1) / 2) * width)
                ys.append(line["success_rate"])
                lo.append(line["success_rate"] - line["success_lo95"])
                hi.append(line["success_hi95"] - line["success_rate"])
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=planner)
        ax.set_xticks(range(len(columns)), [f"{c}\n({clock})" for c, clock in columns], fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(scene)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("mission success (95 % Wilson)")
    axes[-1].legend(fontsize=8)
    fig.savefig(path, dpi=120)
    return path


# --- the study -------------------------------------------------------------------------------------


def run_study(
    missions: Sequence[Mission],
    out_dir: Path,
    timeout_s: float | None = None,
    record: bool = False,
    wall_limit_s: float = 3600.0,
    flyer: Callable[..., dict[str, Any]] = fly,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Fly every mission not yet in out_dir/missions.csv (one at a time), then write the summary and the
    plot from every row there. Returns {'flown', 'skipped', 'failed', 'csv', 'summary', 'plot'}."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "missions.csv"
    rows = read_rows(csv_path)
    todo = pending(missions, rows)
    skipped = len(missions) - len(todo)
    if skipped:
        say(f"fault study: {skipped} of {len(missions)} missions already in {csv_path}: skipped")
    failed = []
    started = time.monotonic()
    for i, mission in enumerate(todo, 1):
        try:
            row = flyer(mission, out_dir, timeout_s=timeout_s, record=record, wall_limit_s=wall_limit_s)
        except RuntimeError as e:
            failed.append(mission.describe())
            say(f"[{i}/{len(todo)}] {mission.describe()}: FAILED TO RUN (no row; a rerun tries again): {e}")
            continue
        append_row(csv_path, row)
        rows.append(row)
        spent = time.monotonic() - started
        eta = spent / i * (len(todo) - i)
        travel = "-" if row["travel_time_s"] is None else f"{row['travel_time_s']:.1f} s"
        say(
            f"[{i}/{len(todo)}] {mission.describe()}: {'SUCCESS' if row['success'] else 'failure'}"
            f" {row['reached']}/{row['n']} reached ({row['taken_out']} taken out), {row['collided']}"
            f" collided, travel {travel}, wall {row['wall_s']:.0f} s; left ~{eta / 60:.0f} min"
        )
    summary = summarise([r for r in rows if r["condition"] in CONDITIONS])
    paths: dict[str, Any] = {"csv": csv_path, "summary": None, "plot": None}
    if summary:
        paths["summary"] = write_summary(summary, out_dir / "summary.csv")
        paths["plot"] = plot(summary, out_dir / "success.png")
    return {"flown": len(todo) - len(failed), "skipped": skipped, "failed": failed, "lines": summary, **paths}


def print_summary(summary: Sequence[dict[str, Any]], say: Callable[[str], None] = print) -> None:
    for s in summary:
        diff = ""
        if s["success_diff_vs_clean"] is not None and s["condition"] != s["baseline"]:
            diff = (
                f"; vs {s['baseline']} on {s['paired_missions']} seeds: success"
                f" {s['success_diff_vs_clean']:+.2f},"
                f" reached {s['reached_diff_vs_clean']:+.2f}"
            )
        say(
            f"  {s['scene']} {s['planner']} {s['condition']} ({s['clock']}): success"
            f" {s['successes']}/{s['missions']}"
            f" = {s['success_rate']:.2f} [{s['success_lo95']:.2f}, {s['success_hi95']:.2f}], reached"
            f" {s['reached']}/{s['drones']} = {s['reached_rate']:.2f} [{s['reached_lo95']:.2f},"
            f" {s['reached_hi95']:.2f}]{diff}"
        )


def conditions_help() -> str:
    lines = []
    for c in CONDITIONS.values():
        deadline = (
            ""
            if c.sim_tick_deadline_s is None
            else f", --tick-deadline {c.sim_tick_deadline_s:g} in sim time"
        )
        flags = " ".join(c.argv(8, 3)) or "(none)"
        lines.append(f"  {c.name:<10} {c.clock} time{deadline}: {c.what}; at n = 8, seed 3: {flags}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="launch/bench.py faults study",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="conditions (the clock each runs in by default; docs/faults.md):\n" + conditions_help(),
    )
    parser.add_argument(
        "--scenes", default="forest,corridor", help="forest, corridor or scenario files (default %(default)s)"
    )
    parser.add_argument(
        "--seeds", action="append", default=[], metavar="[SCENE=]SEEDS",
        help="seeds of every scene (0-3) or of one (corridor=1000-1002); repeatable"
        " (default: forest 0-19, corridor 1000-1009)",
    )  # fmt: skip
    parser.add_argument(
        "--planners",
        default=",".join(DEFAULT_PLANNERS),
        help=f"of {', '.join(PLANNERS)} (default %(default)s)",
    )
    parser.add_argument("--conditions", default=",".join(CONDITIONS), help="of the list below (default: all)")
    parser.add_argument(
        "--clock", choices=("auto", "sim", "real"), default="auto",
        help="auto: each condition in its own clock (default); sim or real: every condition in that one",
    )  # fmt: skip
    parser.add_argument("--n", type=int, default=None, help="drones (default: the scene's, 8)")
    parser.add_argument(
        "--timeout", type=float, default=None, help="mission timeout, sim seconds (default: the scene's)"
    )
    parser.add_argument(
        "--wall-limit",
        type=float,
        default=3600.0,
        help="wall seconds before a mission is stopped (default %(default)s)",
    )
    parser.add_argument(
        "--record",
        action="store_true",
        help="keep each mission's run.mcap (off by default: 0.5 MB or more a second of flight)",
    )
    parser.add_argument("--out", default="runs/fault-study", help="the study's folder (default %(default)s)")
    parser.add_argument(
        "--dry-run", action="store_true", help="print the missions and their swarm.py flags, fly none"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scenes = apply_seeds(parse_scenes(args.scenes), args.seeds)
        planners = parse_names(args.planners, PLANNERS, "--planners")
        conditions = parse_names(args.conditions, list(CONDITIONS), "--conditions")
        missions = plan_missions(scenes, planners, conditions, args.clock, args.n)
        out_dir = Path(args.out)
        if args.dry_run:
            done = {row_key(r) for r in read_rows(out_dir / "missions.csv")}
            for m in missions:
                n = m.n if m.n is not None else scenario_n(m.scene.path)
                mark = "done" if m.key in done else "todo"
                print(
                    f"{mark} {m.describe()}: launch/swarm.py"
                    f" {' '.join(m.swarm_args(n, args.timeout, args.record))}"
                )
            return 0
        blind = [c for c in conditions if not CONDITIONS[c].baseline]
        for clock in sorted({m.clock for m in missions if m.condition.name in blind}):
            if not any(m.clock == clock and m.condition.baseline for m in missions):
                print(
                    f"fault study: no clean condition in {clock} time among --conditions: the {clock}-time"
                    f" rows get no difference against clean unless {out_dir}/missions.csv has one"
                )
        print(f"fault study: {len(missions)} missions into {out_dir} (one swarm at a time)")
        done = run_study(missions, out_dir, args.timeout, args.record, args.wall_limit)
    except FaultStudyError as e:
        print(f"launch/bench.py faults study: error: {e}", file=sys.stderr)
        return 2
    print(
        f"fault study: {done['flown']} flown, {done['skipped']} skipped, {len(done['failed'])} failed to run"
    )
    print_summary(done["lines"])
    print(f"fault study: {done['csv']}, {done['summary']}, {done['plot']}")
    return 1 if done["failed"] else 0
