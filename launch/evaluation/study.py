"""The paper's success-rate and travel-time study (Sec. EXPERIMENTS, Fig. "success rate"): planners flown
over the number of drones at 10 % density and over the obstacle density at 8 drones, in forest and
corridor scenes, in process (launch/evaluation/inprocess.py; each row's planner resolved as
`swarm.py --sim-time`
resolves it, agent/planners/settings.py).

`python launch/evaluate.py --protocol paper|quick --planners ... --out DIR` dispatches here. DIR gets
`missions.csv` (one row per mission, appended as each mission ends, so a rerun skips what is done),
`summary.csv` / `summary.md` (rates with 95 % Wilson intervals, travel times) and the two panels
`panel_n.png` and `panel_density.png`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.planners import PLANNERS
from agent.planners.base import DroneConfig
from agent.planners.settings import IN_PROCESS_PLANNERS, PlannerSettings, resolve
from agent.planners.shipped import MODEL_PLANNERS, STUDY_MODELS
from agent.policy.ablations import ABLATIONS
from agent.policy.files import project_path
from launch.evaluation.missions import collision_kinds, with_density
from launch.evaluation.progress import progress_bar, progress_line
from launch.evaluation.runners import Job, MissionError, run_distributed, run_pool, run_ray
from launch.paths import ROOT
from world.scenarios import ExpandedScenario, Scenario, ScenarioError, load_scenario

# The paper's two test scenes; each condition is derived from them by overriding N and density.
DEFAULT_SCENES = ("scenarios/forest-d10-n8.yaml", "scenarios/corridor-d10-n8.yaml")
EXPERT_BUDGET_S = 0.35  # the paper's MADER budget per optimisation
# Study seeds start here, clear of the seeds the data and model-selection recipes fly (0-19, 100-123,
# 200-203, 300-311), so a learned row is not scored on its own training worlds.
SEED_BASE = 1000
# The model planners (MODEL_PLANNERS: the learned network and the paper's ablations) fly their shipped
# models (agent/planners/shipped.py STUDY_MODELS) unless --checkpoint names others; the plain planners
# fly as they are, by their evaluate.py name.
PLAIN_PLANNERS = tuple(sorted(name for name in [*PLANNERS, *IN_PROCESS_PLANNERS] if name != "learned"))
LABELS = {  # the paper's names in the legends
    "learned": "ours",
    **{name: ablation.label for name, ablation in ABLATIONS.items()},
    "expert": "MADER-style",
    "direct": "test planner",
}

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


class StudyError(ValueError):
    """A study cannot run as asked (a missing model, a clash with the missions already in --out)."""


# --- protocols -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    n_agents: int
    density: float


@dataclass(frozen=True)
class Protocol:
    """Two sweeps that share one condition: N at `base_density`, density at `base_n`.
    `missions` per condition are split between the scenes; `timeout_s` overrides the scenes' own."""

    name: str
    n_sweep: tuple[int, ...]
    density_sweep: tuple[float, ...]
    base_n: int
    base_density: float
    missions: int
    timeout_s: float | None = None

    def conditions(self) -> list[Condition]:
        """The N sweep, then the density sweep, the shared condition once."""
        out = [Condition(n, self.base_density) for n in self.n_sweep]
        out += [Condition(self.base_n, d) for d in self.density_sweep]
        return list(dict.fromkeys(out))


PROTOCOLS = {
    "paper": Protocol("paper", (4, 8, 12, 16, 20, 25), (0.05, 0.10, 0.15, 0.20, 0.25), 8, 0.10, 50),
    # Sized for 2 cores, the study's six planners, well under 20 minutes (docs/RESULTS.md "Quick"):
    # one mission a scene and condition, missions cut at 30 s sim (the expert's take 5-10 s).
    "quick": Protocol("quick", (4, 8, 16), (0.05, 0.10, 0.20), 8, 0.10, 2, timeout_s=30.0),
}


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval for a binomial rate (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be within 0..{n}, got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Exact ends at 0 and n: rounding would put the rate a hair outside its own interval.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def derive_scenario(base: Scenario, condition: Condition, timeout_s: float | None = None) -> Scenario:
    """`base` with its drone count and its generator's obstacle density set to `condition`."""
    config = base.world.config
    if not hasattr(config, "density"):
        raise StudyError(
            f"scenario {base.name} ({base.source}): generator {base.world.generator!r} has no obstacle"
            " density to set; the study needs a generator with one (forest, corridor)"
        )
    if base.agents.placement == "explicit" and len(base.agents.explicit) != condition.n_agents:
        raise StudyError(
            f"scenario {base.name} ({base.source}) places {len(base.agents.explicit)} drones explicitly;"
            f" the study needs {condition.n_agents}"
        )
    agents = dataclasses.replace(base.agents, count=condition.n_agents)
    scenario = dataclasses.replace(with_density(base, condition.density), agents=agents)
    if timeout_s is not None:
        scenario = dataclasses.replace(scenario, timeout_s=float(timeout_s))
    return scenario


def parse_condition(text: str) -> Condition:
    """'8@0.1' -> Condition(8, 0.1): N drones at that obstacle density (a fraction)."""
    n, sep, density = text.partition("@")
    try:
        if not sep:
            raise ValueError
        return Condition(int(n), float(density))
    except ValueError:
        raise StudyError(f"--condition takes N@DENSITY (e.g. 8@0.1), got {text!r}") from None


def split_missions(missions: int, n_scenes: int) -> list[int]:
    """Missions per scene: an even split, the remainder to the first scenes."""
    return [missions // n_scenes + (i < missions % n_scenes) for i in range(n_scenes)]


# --- planners --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannerSpec:
    """One row of the study: `name` as the user wrote it, flown by evaluate.py's `runtime` planner."""

    name: str
    runtime: str
    checkpoint: str | None = None
    budget_s: float | None = None


def parse_planners(text: str) -> list[str]:
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise StudyError(f"no planners in --planners {text!r}")
    valid = [*MODEL_PLANNERS, *PLAIN_PLANNERS]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise StudyError(f"unknown planner(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
    return list(dict.fromkeys(names))


def parse_checkpoints(values: Sequence[str] | None) -> dict[str, str]:
    """['learned=models/x.pt', ...] -> {'learned': 'models/x.pt', ...}."""
    out: dict[str, str] = {}
    for value in values or ():
        name, sep, path = value.partition("=")
        if not sep or name not in MODEL_PLANNERS or not path:
            raise StudyError(
                f"--checkpoint takes NAME=PATH with the protocol (NAME one of {', '.join(MODEL_PLANNERS)}),"
                f" got {value!r}"
            )
        out[name] = path
    return out


def planner_specs(
    names: Sequence[str], checkpoints: dict[str, str], expert_budget_s: float | None = None
) -> list[PlannerSpec]:
    """Each requested planner with what it flies (a model planner: its --checkpoint, else the shipped
    model); a model planner without a checkpoint file is an error naming the model, never a silent skip."""
    extra = sorted(set(checkpoints) - set(names))
    if extra:
        raise StudyError(f"--checkpoint given for {', '.join(extra)}, not in --planners")
    specs = []
    for name in names:
        if name in MODEL_PLANNERS:
            path = checkpoints.get(name)
            if path is None and STUDY_MODELS[name].is_file():
                path = str(STUDY_MODELS[name])
            if path is None:
                raise StudyError(
                    f"planner {name!r} needs its trained model: pass --checkpoint {name}=PATH, or train"
                    f" it: python launch/reproduce.py models/forest-d10-n8.recipe.yaml --ablation {name}"
                )
            if not Path(path).is_file():
                raise StudyError(f"planner {name!r}: model file {path} not found")
            specs.append(PlannerSpec(name, "learned", checkpoint=path))
        elif name == "expert":
            budget = EXPERT_BUDGET_S if expert_budget_s is None else float(expert_budget_s)
            if not budget > 0:
                raise StudyError(f"the expert's --budget-s must be positive seconds, got {expert_budget_s}")
            specs.append(PlannerSpec(name, "expert", budget_s=budget))
        else:
            specs.append(PlannerSpec(name, name))
    return specs


@dataclass(frozen=True)
class FlightOptions:
    """The planner flags of a study's command line (agent/planners/settings.py add_planner_args; None:
    not given), for every mission besides its planner: the corridor, goal source and narrow passages
    apply to every direct and learned row, the constraint row to the learned ones, the guidance to the
    expert's."""

    corridor: str | float | None = None  # metres or "off"
    corridor_share: float | None = None
    goal_source: str | None = None
    constraint_row: bool = True
    narrow_passages: bool = False
    guidance: str | None = None


def planner_settings(spec: PlannerSpec, scenario: Scenario, options: FlightOptions) -> PlannerSettings:
    """What one row flies in one scenario: its planner, model and budget with the study's flags where
    they apply, every other setting by the rules of `swarm.py --sim-time` (the in-process missions are
    sim time). ValueError naming the flag for a setting that cannot fly."""
    guided = spec.runtime in ("direct", "learned")
    expert = spec.runtime in ("expert", *IN_PROCESS_PLANNERS)
    return resolve(
        DroneConfig.from_scenario(scenario),
        sim_time=True,
        planner=spec.runtime,
        checkpoint=spec.checkpoint,
        budget_s=spec.budget_s,
        corridor=options.corridor if guided else None,
        corridor_share=options.corridor_share if guided else None,
        goal_source=options.goal_source if guided else None,
        narrow_passages=options.narrow_passages and guided,
        constraint_row=options.constraint_row or spec.runtime != "learned",
        guidance=options.guidance if expert else None,
    )


def _factory(spec: PlannerSpec, scenario: Scenario, options: FlightOptions) -> Callable[[int], Any]:
    """make(agent_id) for one planner in one scenario (picklable: the pool sends it to workers)."""
    drone = DroneConfig.from_scenario(scenario)
    return functools.partial(planner_settings(spec, scenario, options).build, drone, sim_time=True)


def swarm_flags(spec: PlannerSpec, scenario: Scenario, options: FlightOptions) -> tuple[str, ...]:
    """The launch/swarm.py flags that fly `spec` as the in-process study does (for --distributed):
    every setting written out (PlannerSettings.to_argv); a planner no agent process flies is refused."""
    try:
        return tuple(planner_settings(spec, scenario, options).to_argv())
    except ValueError as err:
        raise StudyError(
            f"planner {spec.name!r}: --distributed flies learned, expert, direct: {err}"
        ) from None


def check_planner(spec: PlannerSpec, scenario: Scenario, options: FlightOptions) -> None:
    """Build the planner once before any flight: a bad checkpoint (another drone's limits, or the
    wrong ablation for its name) fails here, not mid-study."""
    planner = _factory(spec, scenario, options)(0)
    ablation = ABLATIONS.get(spec.name)
    if ablation is not None and not ablation.check(planner.policy.config):
        raise StudyError(
            f"planner {spec.name!r}: checkpoint {spec.checkpoint} is not that ablation"
            f" (its PolicyConfig lacks {ablation.switch})"
        )


def settings(spec: PlannerSpec, scenario: Scenario, options: FlightOptions) -> dict[str, Any]:
    """What changes a mission's outcome besides its world: a rerun into the same --out must match."""
    flown = planner_settings(spec, scenario, options)
    out: dict[str, Any] = {"timeout_s": scenario.timeout_s}
    if spec.runtime == "expert":
        out.update(budget_s=flown.budget_s, guidance=flown.guidance)
    if spec.runtime in ("direct", "learned"):
        if flown.corridor is not None:
            out["corridor"] = dataclasses.asdict(flown.corridor)
        if flown.goal_source is not None:
            out["goal_source"] = flown.goal_source
        if flown.narrow_passages:
            out["narrow_passages"] = True
    if spec.runtime == "learned":
        out["checkpoint"] = project_path(flown.checkpoint)  # the CSV names no path of this machine
        if not flown.constraint_row:
            out["constraint_row"] = False
    return out


# --- missions and the CSV --------------------------------------------------------------------------

FIELDS = (
    "scenario",
    "generator",
    "seed",
    "planner",
    "n_agents",
    "density",
    "density_measured",
    "success",
    "reached",
    "collisions",
    "collisions_static",
    "collisions_dynamic",
    "collisions_agent",
    "mean_travel_time_s",
    "travel_times_s",
    "min_distance_obstacles_m",
    "min_distance_agents_m",
    "collisions_per_agent",
    "t_end",
    "replan_ms_p50",
    "replan_ms_p99",
    "wall_s",
    "settings",
)
# Per-agent lists travel as JSON in one cell (null where an agent never reached, say).
LIST_FIELDS = ("travel_times_s", "min_distance_obstacles_m", "min_distance_agents_m", "collisions_per_agent")

MissionKey = tuple[str, str, int, float, int]  # scenario, planner, N, density, seed


def mission_key(scenario: str, planner: str, n_agents: int, density: float, seed: int) -> MissionKey:
    return (scenario, planner, int(n_agents), round(float(density), 6), int(seed))


@dataclass(frozen=True)
class Mission:
    scenario: Scenario  # already derived for the condition
    planner: str
    condition: Condition
    seed: int
    settings_json: str

    @property
    def key(self) -> MissionKey:
        return mission_key(
            self.scenario.name, self.planner, self.condition.n_agents, self.condition.density, self.seed
        )


def plan_missions(
    protocol: Protocol,
    scenes: Sequence[Scenario],
    specs: Sequence[PlannerSpec],
    options: FlightOptions,
    timeout_s: float | None = None,
) -> list[Mission]:
    """Every mission of the study, seed-major: a study stopped early has a few of each condition."""
    timeout = protocol.timeout_s if timeout_s is None else timeout_s
    per_scene = split_missions(protocol.missions, len(scenes))
    missions = []
    for k in range(max(per_scene)):
        for condition in protocol.conditions():
            for scene, count in zip(scenes, per_scene, strict=True):
                if k >= count:
                    continue
                scenario = derive_scenario(scene, condition, timeout)
                for spec in specs:
                    text = json.dumps(settings(spec, scenario, options), sort_keys=True)
                    missions.append(Mission(scenario, spec.name, condition, SEED_BASE + k, text))
    return missions


def _json_cell(values: Iterable[Any]) -> str:
    return json.dumps([None if v is None or not np.isfinite(v) else round(float(v), 4) for v in values])


def mission_row(mission: Mission, expanded: ExpandedScenario, result: dict[str, Any]) -> dict[str, Any]:
    """The CSV row of one flown mission, from its world and the World's result dict."""
    agents = result["agents"]
    kinds = collision_kinds([c["with"] for a in agents for c in a["collisions"]], list(expanded.obstacles))
    density_measured = expanded.density
    plan = result["measurements"]["plan_ms"]
    return {
        "scenario": mission.scenario.name,
        "generator": mission.scenario.world.generator,
        "seed": mission.seed,
        "planner": mission.planner,
        "n_agents": result["n_agents"],
        "density": f"{mission.condition.density:g}",
        "density_measured": "" if density_measured is None else round(float(density_measured), 4),
        "success": int(bool(result["success"])),
        "reached": sum(a["reached"] for a in agents),
        "collisions": sum(kinds.values()),
        "collisions_static": kinds["static"],
        "collisions_dynamic": kinds["dynamic"],
        "collisions_agent": kinds["agent"],
        "mean_travel_time_s": ""
        if result["mean_travel_time_s"] is None
        else round(float(result["mean_travel_time_s"]), 4),
        "travel_times_s": _json_cell(a["travel_time_s"] for a in agents),
        "min_distance_obstacles_m": _json_cell(a["min_distance_obstacles_m"] for a in agents),
        "min_distance_agents_m": _json_cell(a["min_distance_agents_m"] for a in agents),
        "collisions_per_agent": json.dumps([len(a["collisions"]) for a in agents]),
        "t_end": round(float(result["t_end"]), 4),
        "replan_ms_p50": round(float(plan["p50"]), 3),
        "replan_ms_p99": round(float(plan["p99"]), 3),
        "wall_s": round(float(result["measurements"]["wall_s"]), 2),
        "settings": mission.settings_json,
    }


def describe(key: MissionKey) -> str:
    scenario, planner, n, density, seed = key
    return f"{scenario} {planner} N={n} density={density:g} seed {seed}"


def read_rows(csv_path: Path) -> list[dict[str, Any]]:
    """The rows already in `csv_path`, typed (lists decoded). A last line cut off mid-write (the
    process killed) is dropped from the file, so the next append starts on its own line."""
    if not csv_path.exists():
        return []
    text = csv_path.read_text()
    if text and not text.endswith("\n"):
        kept = text[: text.rfind("\n") + 1]
        print(f"study: dropping a cut-off last row of {csv_path.name}", file=sys.stderr)
        csv_path.write_text(kept)
        text = kept
    reader = csv.DictReader(text.splitlines())
    if text and tuple(reader.fieldnames or ()) != FIELDS:
        raise StudyError(
            f"{csv_path.name} in the --out folder has other columns ({reader.fieldnames});"
            " it was written by another version: use another --out"
        )
    return [_typed(row) for row in reader]


def _typed(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(row)
    for name in ("seed", "n_agents", "success", "reached", "collisions"):
        out[name] = int(row[name])
    for name in ("collisions_static", "collisions_dynamic", "collisions_agent"):
        out[name] = int(row[name])
    out["density"] = float(row["density"])
    for name in ("mean_travel_time_s", "density_measured"):
        out[name] = float(row[name]) if row[name] != "" else None
    for name in ("t_end", "replan_ms_p50", "replan_ms_p99", "wall_s"):
        out[name] = float(row[name])
    for name in LIST_FIELDS:
        out[name] = json.loads(row[name])
    return out


def _row_key(row: dict[str, Any]) -> MissionKey:
    return mission_key(row["scenario"], row["planner"], row["n_agents"], row["density"], row["seed"])


class MissionLog:
    """missions.csv, appended one row at a time and flushed to disk as each mission ends."""

    def __init__(self, csv_path: Path) -> None:
        self.path = csv_path
        new = not csv_path.exists() or csv_path.stat().st_size == 0
        self._file = csv_path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=FIELDS)
        if new:
            self._writer.writeheader()
            self._sync()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow(row)
        self._sync()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def pending(missions: Sequence[Mission], done: Sequence[dict[str, Any]]) -> list[Mission]:
    """The missions not yet in the CSV. A done mission flown with other settings (another checkpoint,
    budget or timeout) is an error: mixing them would corrupt the table."""
    flown = {_row_key(row): row for row in done}
    todo = []
    for mission in missions:
        row = flown.get(mission.key)
        if row is None:
            todo.append(mission)
        elif json.loads(row["settings"]) != json.loads(mission.settings_json):
            raise StudyError(
                f"the --out folder already holds {describe(mission.key)} flown with settings"
                f" {row['settings']}, this run asks {mission.settings_json}: use another --out"
            )
    return todo


# --- summary and panels ----------------------------------------------------------------------------

SUMMARY_FIELDS = (
    "planner",
    "n_agents",
    "density",
    "missions",
    "successes",
    "success_rate",
    "success_lo95",
    "success_hi95",
    "collision_free",
    "collision_free_rate",
    "collision_free_lo95",
    "collision_free_hi95",
    "drones",
    "reached",
    "travel_time_mean_s",
    "travel_time_std_s",
    "travel_time_drones",
    "scenes",
)


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (planner, N, density) over every scene: success (every drone reached its goal
    without a collision) and collision-free rates with 95 % Wilson intervals; travel time over the
    drones that reached their goals without a collision (the paper's "successful trajectories")."""
    groups: dict[tuple[str, int, float], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["planner"], row["n_agents"], row["density"]), []).append(row)
    order = {name: i for i, name in enumerate(dict.fromkeys(r["planner"] for r in rows))}
    out = []
    for (planner, n, density), group in sorted(groups.items(), key=lambda kv: (order[kv[0][0]], *kv[0][1:])):
        successes = sum(r["success"] for r in group)
        clean = sum(r["collisions"] == 0 for r in group)
        times = [
            t
            for r in group
            for t, hits in zip(r["travel_times_s"], r["collisions_per_agent"], strict=True)
            if t is not None and hits == 0
        ]
        scenes: dict[str, int] = {}
        for r in group:
            scenes[r["scenario"]] = scenes.get(r["scenario"], 0) + 1
        lo, hi = wilson_interval(successes, len(group))
        clo, chi = wilson_interval(clean, len(group))
        out.append(
            {
                "planner": planner,
                "n_agents": n,
                "density": density,
                "missions": len(group),
                "successes": successes,
                "success_rate": successes / len(group),
                "success_lo95": lo,
                "success_hi95": hi,
                "collision_free": clean,
                "collision_free_rate": clean / len(group),
                "collision_free_lo95": clo,
                "collision_free_hi95": chi,
                "drones": sum(r["n_agents"] for r in group),
                "reached": sum(r["reached"] for r in group),
                "travel_time_mean_s": float(np.mean(times)) if times else None,
                "travel_time_std_s": float(np.std(times)) if times else None,
                "travel_time_drones": len(times),
                "scenes": " ".join(f"{name}:{count}" for name, count in sorted(scenes.items())),
            }
        )
    return out


def _in_n_sweep(line: dict[str, Any], protocol: Protocol) -> bool:
    return math.isclose(line["density"], protocol.base_density)


def _in_density_sweep(line: dict[str, Any], protocol: Protocol) -> bool:
    return line["n_agents"] == protocol.base_n


def _markdown_line(s: dict[str, Any]) -> str:
    travel = (
        "-"
        if s["travel_time_mean_s"] is None
        else f"{s['travel_time_mean_s']:.2f} ± {s['travel_time_std_s']:.2f} ({s['travel_time_drones']})"
    )
    return (
        f"| {s['planner']} | {s['n_agents']} | {100 * s['density']:g} % | {s['missions']}"
        f" | {s['successes']}/{s['missions']} = {100 * s['success_rate']:.0f} %"
        f" [{100 * s['success_lo95']:.0f}, {100 * s['success_hi95']:.0f}]"
        f" | {100 * s['collision_free_rate']:.0f} %"
        f" [{100 * s['collision_free_lo95']:.0f}, {100 * s['collision_free_hi95']:.0f}]"
        f" | {s['reached']}/{s['drones']} | {travel} | {s['scenes']} |"
    )


def write_summary(
    summary: Sequence[dict[str, Any]], out_dir: Path, title: str, protocol: Protocol
) -> tuple[Path, Path]:
    """summary.csv (every line) and summary.md: the two sweeps as the paper draws them (their shared
    condition in both), then any other condition the CSV holds."""
    csv_path, md_path = out_dir / "summary.csv", out_dir / "summary.md"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for line in summary:
            writer.writerow({k: ("" if v is None else v) for k, v in line.items()})
    lines = [
        f"# {title}",
        "",
        "Success: every drone reached its goal without a collision. Collision-free: no collision at all."
        " Brackets: 95 % Wilson interval. Travel time: mean ± std (drones) over the drones that reached"
        " their goal without a collision. Scenes: missions per scene.",
    ]
    sections = [
        (f"Against the number of drones (density {100 * protocol.base_density:g} %)", "n_agents",
         lambda s: _in_n_sweep(s, protocol)),
        (f"Against the obstacle density (N = {protocol.base_n})", "density",
         lambda s: _in_density_sweep(s, protocol)),
        ("Other conditions", "n_agents",
         lambda s: not _in_n_sweep(s, protocol) and not _in_density_sweep(s, protocol)),
    ]  # fmt: skip
    order = {name: i for i, name in enumerate(dict.fromkeys(s["planner"] for s in summary))}
    for heading, x_field, keep in sections:
        chosen = sorted((s for s in summary if keep(s)), key=lambda s: (order[s["planner"]], s[x_field]))
        if not chosen and heading == "Other conditions":
            continue
        lines += [
            "",
            f"## {heading}",
            "",
            "| planner | N | density | missions | success | collision-free | drones reached"
            " | travel time (s) | scenes |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *(_markdown_line(s) for s in chosen),
        ]
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def plot_panels(summary: Sequence[dict[str, Any]], out_dir: Path, protocol: Protocol) -> list[Path]:
    """The paper's two panels: success rate (Wilson bars) and travel time (± std) against N at the
    base density, and against density at the base N; one line per planner."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = [
        (
            "panel_n.png",
            "n_agents",
            "number of drones N",
            lambda s: _in_n_sweep(s, protocol),
            f"density {100 * protocol.base_density:g} %",
        ),
        (
            "panel_density.png",
            "density",
            "obstacle density (%)",
            lambda s: _in_density_sweep(s, protocol),
            f"N = {protocol.base_n}",
        ),
    ]
    paths = []
    planners = list(dict.fromkeys(s["planner"] for s in summary))
    for filename, x_field, x_label, keep, fixed in panels:
        fig = Figure(figsize=(6.4, 6.4), constrained_layout=True)
        FigureCanvasAgg(fig)
        ax_rate, ax_time = fig.subplots(2, 1, sharex=True)
        ticks: set[float] = set()
        for planner in planners:
            line = sorted(
                (s for s in summary if s["planner"] == planner and keep(s)), key=lambda s: s[x_field]
            )
            if not line:
                continue
            scale = 100.0 if x_field == "density" else 1.0
            x = [scale * s[x_field] for s in line]
            ticks.update(x)
            rate = np.array([100 * s["success_rate"] for s in line])
            bars = np.array(
                [[100 * s["success_lo95"] for s in line], [100 * s["success_hi95"] for s in line]]
            )
            label = f"{planner} ({LABELS[planner]})" if planner in LABELS else planner
            ax_rate.errorbar(
                x,
                rate,
                yerr=np.maximum(0.0, [rate - bars[0], bars[1] - rate]),
                marker="o",
                capsize=3,
                label=label,
            )
            mean = [np.nan if s["travel_time_mean_s"] is None else s["travel_time_mean_s"] for s in line]
            std = [np.nan if s["travel_time_std_s"] is None else s["travel_time_std_s"] for s in line]
            ax_time.errorbar(x, mean, yerr=std, marker="o", capsize=3, label=label)
        ax_rate.set_ylabel("success rate (%)")
        ax_rate.set_ylim(-5, 105)
        ax_rate.set_title(f"{fixed}; bars: 95 % Wilson interval")
        ax_time.set_ylabel("travel time (s), mean ± std")
        ax_time.set_xlabel(x_label)
        if ticks:
            ax_time.set_xticks(sorted(ticks))
        for ax in (ax_rate, ax_time):
            ax.grid(alpha=0.3)
        if ax_rate.get_legend_handles_labels()[0]:  # a sweep with no lines of its own (one condition)
            ax_rate.legend(fontsize="small")
        path = out_dir / filename
        fig.savefig(path, dpi=120)
        paths.append(path)
    return paths


# --- the study -------------------------------------------------------------------------------------


def run_study(
    protocol: str | Protocol,
    planners: Sequence[str],
    out_dir: Path,
    scenario_files: Sequence[str | Path] | None = None,
    checkpoints: dict[str, str] | None = None,
    expert_budget_s: float | None = None,
    timeout_s: float | None = None,
    options: FlightOptions | None = None,
    workers: int = 1,
    quiet: bool = False,
    ray_address: str | None = None,
    distributed: bool = False,
    conditions: Sequence[Condition] | None = None,
    max_missions: int | None = None,
) -> dict[str, Any]:
    """Fly every mission of `protocol` not yet in `out_dir`/missions.csv, then write the summary and
    the panels over every row of the CSV. Missions fly in a local pool of `workers` processes, as Ray
    tasks (`ray_address`), or through the real processes one at a time (`distributed`). `conditions`
    keeps only those of the protocol's; `max_missions` flies at most that many of the pending missions
    (seed-major, so a slice holds a few of every condition) and summarises what the CSV holds.
    Returns {'flown', 'skipped', 'csv', 'summary', 'panels'}.
    Raises StudyError / ScenarioError / FileNotFoundError before any flight for a bad request, and
    MissionError (rows so far kept) when a mission fails."""
    if isinstance(protocol, str):
        if protocol not in PROTOCOLS:
            raise StudyError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
        protocol = PROTOCOLS[protocol]
    options = options or FlightOptions()
    specs = planner_specs(planners, checkpoints or {}, expert_budget_s)
    files = list(scenario_files) if scenario_files else [ROOT / f for f in DEFAULT_SCENES]
    scenes = [load_scenario(f) for f in files]
    names = [s.name for s in scenes]
    if len(set(names)) != len(names):
        raise StudyError(f"two scenario files share a name ({', '.join(names)}); rows are keyed by it")
    missions = plan_missions(protocol, scenes, specs, options, timeout_s)
    if conditions is not None:
        unknown = [c for c in conditions if c not in protocol.conditions()]
        if unknown:
            valid = ", ".join(f"{c.n_agents}@{c.density:g}" for c in protocol.conditions())
            raise StudyError(
                f"condition(s) {', '.join(f'{c.n_agents}@{c.density:g}' for c in unknown)} are not in the"
                f" {protocol.name} protocol's: {valid}"
            )
        missions = [m for m in missions if m.condition in set(conditions)]
    for scene in scenes:  # every planner built once per scene before anything flies
        probe = derive_scenario(scene, Condition(protocol.base_n, protocol.base_density))
        for spec in specs:
            check_planner(spec, probe, options)

    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "missions.csv"
    todo = pending(missions, read_rows(csv_path))
    left_for_later = 0
    if max_missions is not None:
        left_for_later = max(0, len(todo) - max_missions)
        todo = todo[:max_missions]
    if not quiet:
        print(
            f"study {protocol.name}: {len(missions)} missions, {len(missions) - len(todo) - left_for_later}"
            f" already in {csv_path.name}, {len(todo)} to fly"
            f" {_where(workers, len(todo), ray_address, distributed)}"
            + (f", {left_for_later} left for a later run (--max-missions)" if left_for_later else ""),
            file=sys.stderr,
            flush=True,
        )
    factories = {}
    jobs = []
    for mission in todo:
        spec = next(s for s in specs if s.name == mission.planner)
        cache = (spec.name, mission.scenario.name)  # the planner depends on the drone, not the world
        if cache not in factories:
            factories[cache] = (
                _factory(spec, mission.scenario, options),
                swarm_flags(spec, mission.scenario, options) if distributed else (),
            )
        make, flags = factories[cache]
        jobs.append(Job(mission, make, flags, mission_row, describe(mission.key)))

    log = MissionLog(csv_path)
    start = time.perf_counter()
    bar = progress_bar(len(jobs), f"study {protocol.name}", "mission", quiet)
    try:
        if distributed:
            rows_in = run_distributed(jobs, out_dir / "distributed")
        elif ray_address is not None:
            rows_in = run_ray(jobs, ray_address)
        else:
            rows_in = run_pool(jobs, workers)
        for i, row in enumerate(rows_in, 1):  # each row written the moment its mission ends
            log.write(row)
            _progress(row, i, len(jobs), start, quiet, bar)
    finally:
        bar.close()
        log.close()

    rows = read_rows(csv_path)
    unique = list({_row_key(r): r for r in reversed(rows)}.values())[::-1]  # the first row of each mission
    if len(unique) < len(rows) and not quiet:
        # Two runs into one --out at once can both fly a mission; count it once.
        print(
            f"study: {len(rows) - len(unique)} repeated mission rows in {csv_path.name}, counted once",
            file=sys.stderr,
        )
    rows = unique
    summary = summarise(rows)
    title = f"Study ({protocol.name} protocol): {len(rows)} missions in {csv_path.name}"
    summary_csv, summary_md = write_summary(summary, out_dir, title, protocol)
    panels = plot_panels(summary, out_dir, protocol)
    return {
        "flown": len(jobs),
        "skipped": len(missions) - len(jobs) - left_for_later,
        "left_for_later": left_for_later,
        "csv": csv_path,
        "summary": summary,
        "summary_files": [summary_csv, summary_md],
        "panels": panels,
    }


def _where(workers: int, missions: int, ray_address: str | None, distributed: bool) -> str:
    if distributed:
        return "one at a time through the real processes (--distributed)"
    if ray_address is not None:
        return f"as Ray tasks ({ray_address})"
    return f"with {max(1, min(workers, missions))} worker(s)"


def _progress(row: dict[str, Any], i: int, total: int, start: float, quiet: bool, bar: Any) -> None:
    if quiet:
        return
    elapsed = time.perf_counter() - start
    progress_line(
        bar,
        f"[{i}/{total}] {row['scenario']} {row['planner']} N={row['n_agents']} density={row['density']}"
        f" seed {row['seed']}: {'SUCCESS' if row['success'] else 'FAIL'} reached {row['reached']}"
        f"/{row['n_agents']} collisions {row['collisions']} wall {row['wall_s']:.0f} s"
        f" (elapsed {elapsed:.0f} s, about {elapsed / i * (total - i):.0f} s left)",
    )
    bar.update()


# Flags of single-scenario evaluate.py that mean nothing to a protocol run (the protocol sets them).
_SINGLE_ONLY = {"seeds": "--seeds", "n": "--n", "planner": "--planner", "json": "--json"}


def main_from_args(args: argparse.Namespace) -> int:
    """`evaluate.py --protocol ...`: the study from evaluate.py's parsed flags."""
    try:
        given = [flag for field, flag in _SINGLE_ONLY.items() if getattr(args, field) not in (None, False)]
        if given:
            raise StudyError(f"{', '.join(given)} belong to single-scenario runs, not --protocol")
        if args.planners is None:
            raise StudyError("--protocol needs --planners (e.g. --planners expert,direct)")
        if args.ray is not None and args.distributed:
            raise StudyError("--ray and --distributed are two ways to fly the missions: choose one")
        if args.out is None:
            raise StudyError("--protocol needs --out DIR (the missions CSV, summary and panels go there)")
        report = run_study(
            args.protocol,
            parse_planners(args.planners),
            Path(args.out),
            scenario_files=args.scenario,
            checkpoints=parse_checkpoints(args.checkpoint),
            expert_budget_s=args.budget_s,
            timeout_s=args.timeout,
            options=FlightOptions(
                corridor=args.corridor,
                corridor_share=args.corridor_share,
                goal_source=args.goal_source,
                constraint_row=not args.no_constraint_row,
                narrow_passages=args.narrow_passages,
                guidance=args.guidance,
            ),
            workers=args.workers if args.workers is not None else (os.cpu_count() or 1),
            ray_address=args.ray,
            distributed=args.distributed,
            conditions=[parse_condition(c) for c in args.condition] if args.condition else None,
            max_missions=args.max_missions,
        )
    except (
        StudyError,
        ScenarioError,
        ValueError,
        FileNotFoundError,
        NotImplementedError,
        MissionError,
    ) as err:
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    later = report["left_for_later"]
    print(
        f"flew {report['flown']} missions, skipped {report['skipped']} already done"
        f"{f', left {later} for a later run' if later else ''};"
        f" {report['csv']}, {', '.join(str(p) for p in report['summary_files'])},"
        f" {', '.join(str(p) for p in report['panels'])}"
    )
    return 0
