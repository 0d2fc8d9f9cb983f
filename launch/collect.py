"""`python launch/collect.py --seeds 0-19 --out data/forest-d10-n8`: the imitation data set.

Flies the privileged expert (MADER-style, unlimited budget, as the paper's data source) in process
(launch/evaluation/inprocess.py: the runtime's sim-time semantics, no Zenoh) over the given seeds of a
scenario
(default: the paper's training setting, scenarios/forest-d10-n8.yaml), with the LiDAR on, and
records at every tick, for every flying drone, its scan, state, goal and the expert's trajectory
from that instant, plus `--random` random feasible trajectories from its state labelled by
Definition 1 against the tick's joint point cloud (agent/policy/safe_set.py). One file per mission
(`mission-<seed>.npz`, format in agent/policy/dataset.py), and `manifest.json` listing them.

Resumable: a seed whose file exists is skipped (`--force` redoes it). Repeatable per seed up to
ProxQP's last bits (its results vary with heap alignment in the 1e-15 range).
Progress goes to stderr; each finished mission prints a line.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.corridor import CorridorConfig
from agent.expert.config import GUIDANCE_SCOPES, ExpertConfig
from agent.planners.base import DroneConfig, Plan, ScanInput
from agent.planners.dagger import DaggerPlanner
from agent.planners.expert import ExpertPlanner
from agent.planners.learned import LearnedPlanner
from agent.policy.dataset import MissionRecorder, load_mission, save_mission
from agent.policy.files import write_json_atomically
from agent.policy.safe_set import SafeSetLabeller, cloud_without_self, joint_cloud, sample_trajectories
from agent.policy.training import end_point_angles
from agent.projection import Projector
from comms.ranges import parse_ranges
from launch.evaluation.inprocess import run_inprocess
from launch.evaluation.progress import progress_bar, progress_line
from launch.paths import ROOT
from world.scenarios import ScenarioError, expand, load_scenario
from world.sim import World

DEFAULT_SCENARIO = ROOT / "scenarios" / "forest-d10-n8.yaml"


@dataclass(frozen=True)
class CollectConfig:
    scenario: Path
    out: Path
    random_per_sample: int = 35  # the paper: 560k random trajectories for ~16k samples
    n_agents: int | None = None
    max_ticks: int | None = None
    force: bool = False
    # The expert's guide: "sensed" (only obstacles within R, so labels depend on what the learner
    # can sense) or "global" (every static obstacle; labels the learner cannot explain).
    guidance: str = "sensed"
    # DAgger: the learner at this checkpoint flies, the expert labels and takes over when the
    # learner's plan comes within takeover_margin_m of an obstacle (agent/planners/dagger.py).
    dagger: Path | None = None
    round: int = 0
    takeover_margin_m: float = 0.3
    # DAgger: the learner flies inside its scan corridor with this clearance (agent/corridor.py),
    # as the shipped planner does; None: the paper's projection alone.
    corridor_m: float | None = None
    corridor_share: float = 1.0  # CorridorConfig.share: 0.5 flies as swarm.py's learned planner does
    # "scan" / "scan_memory" guidance: the narrow ladder of the expert's scan guide
    # (ExpertConfig.scan_guide_narrow_m), to match a learner trained with PolicyConfig.guide_narrow_m.
    guide_narrow_m: tuple[float, ...] = ()


def mission_path(out: Path, seed: int) -> Path:
    return out / f"mission-{seed}.npz"


class _TickRecorder:
    """The `on_tick` observer: turns each tick's scans and plans into samples."""

    def __init__(
        self, world_meta: dict[str, Any], config: CollectConfig, seed: int, projector: Projector
    ) -> None:
        self.recorder = MissionRecorder(world_meta)
        self.config = config
        self.seed = seed
        self.projector = projector
        self.labeller = SafeSetLabeller(projector.spline, margin_start=2.0 * world_meta["radius"])
        self.radius = world_meta["radius"]

    def __call__(self, world: World, scans: dict[int, ScanInput], plans: dict[int, Plan]) -> None:
        ids = sorted(scans)
        cloud = joint_cloud([scans[i].position for i in ids], [scans[i].points for i in ids])
        for i in ids:
            scan, plan = scans[i], plans[i]
            rng = np.random.default_rng([self.seed, scan.tick, i])
            random_cp = sample_trajectories(
                self.projector, scan.velocity, scan.acceleration, self.config.random_per_sample, rng
            )
            own_cloud = cloud_without_self(cloud, scan.position, self.radius)
            safe = self.labeller.is_safe(scan.position[None, None, :] + random_cp, own_cloud)
            label_q = getattr(plan, "label_q", None)  # DAgger: the expert's plan, not the flown one
            self.recorder.add(
                tick=scan.tick,
                agent=i,
                t=scan.t,
                state={
                    "position": scan.position,
                    "velocity": scan.velocity,
                    "acceleration": scan.acceleration,
                    "quaternion": scan.quaternion,
                    "goal": scan.goal,
                },
                points=scan.points,
                q=plan.q if label_q is None else label_q,
                status=plan.status.value if label_q is None else plan.label_status,
                random_q=random_cp.transpose(0, 2, 1).reshape(len(random_cp), -1),  # axis-major q
                random_safe=safe,
            )
        if world.tick % 15 == 0:
            print(
                f"collect: seed {self.seed} t={world.t:5.1f}s flying {len(ids)} samples {len(self.recorder)}",
                file=sys.stderr,
                flush=True,
            )


def collect_mission(config: CollectConfig, seed: int) -> dict[str, Any]:
    """Fly one seed and write its file; returns its manifest row."""
    path = mission_path(config.out, seed)
    if path.exists() and not config.force:
        data = load_mission(path)
        return {
            **data.meta["outcome"],
            "seed": seed,
            "file": path.name,
            "samples": len(data),
            "skipped": True,
        }
    start = time.perf_counter()
    scenario = load_scenario(config.scenario)
    expanded = expand(scenario, n_agents=config.n_agents, seed=seed)
    drone = DroneConfig.from_scenario(scenario)
    lim = scenario.limits
    meta = {
        "scenario": scenario.name,
        "seed": seed,
        "n_agents": expanded.n_agents,
        "v_max": list(map(float, lim.v_max)),
        "a_max": list(map(float, lim.a_max)),
        "horizon": lim.horizon,
        "radius": lim.radius,
        "sensing_range": scenario.sensing.range,
        "rate_hz": scenario.sensing.rate_hz,
        "random_per_sample": config.random_per_sample,
        "margin_start": 2.0 * lim.radius,
        "margin_end": 0.0,
        "expert_budget_s": None,
        "expert_guidance": config.guidance,
        "round": config.round,
        "learner": None if config.dagger is None else config.dagger.name,
        "takeover_margin_m": None if config.dagger is None else config.takeover_margin_m,
        "learner_corridor_m": None if config.dagger is None else config.corridor_m,
        "learner_corridor_share": None if config.dagger is None else config.corridor_share,
    }
    # Cold QP solves: the random trajectories must be the same run after run.
    recorder = _TickRecorder(meta, config, seed, Projector(drone.spline, drone.limits, warm_start=False))
    planners: list[Any] = []

    def make(i: int) -> Any:
        expert_config = ExpertConfig(
            guidance_scope=config.guidance, scan_guide_narrow_m=config.guide_narrow_m
        )
        expert = ExpertPlanner(drone, i, expert_config=expert_config)
        if config.dagger is None:
            return expert
        corridor = (
            None
            if config.corridor_m is None
            else CorridorConfig(clearance_m=config.corridor_m, share=config.corridor_share)
        )
        learner = LearnedPlanner(drone, config.dagger, warm_start=False, corridor=corridor)
        planners.append(DaggerPlanner(learner, expert, config.takeover_margin_m))
        return planners[-1]

    result = run_inprocess(expanded, make, max_ticks=config.max_ticks, lidar=True, on_tick=recorder)
    samples = recorder.recorder
    outcome = {
        "completed": result["status_counts"].get("flying", 0) == 0,  # False when --max-ticks cut it
        "success": bool(result["success"]),
        "reached": sum(a["reached"] for a in result["agents"]),
        "collisions": sum(len(a["collisions"]) for a in result["agents"]),
        "t_end": result["t_end"],
    }
    if planners:
        outcome["learner_ticks"] = sum(p.ticks for p in planners)
        outcome["takeovers"] = sum(p.takeovers for p in planners)
    data = samples.finish(outcome=outcome)
    save_mission(path, data)
    return {
        **outcome,
        "seed": seed,
        "file": path.name,
        "samples": len(data),
        "safe_fraction": float(data.random_safe.mean()) if data.random_safe.size else None,
        "label_goal_angle_deg": label_goal_angles(data),
        "wall_s": time.perf_counter() - start,
        "skipped": False,
    }


def label_goal_angles(data: Any) -> dict[str, float] | None:
    """How far the labels turn from the straight goal: training.end_point_angles against goal - position."""
    return end_point_angles(data.q, data.goal - data.position) if len(data) else None


def write_manifest(out: Path, config: CollectConfig, rows: list[dict[str, Any]]) -> Path:
    """manifest.json, atomically: the missions, their outcomes and the totals."""
    manifest = {
        "scenario": config.scenario.stem,
        "random_per_sample": config.random_per_sample,
        "guidance": config.guidance,
        "guide_narrow_m": list(config.guide_narrow_m),
        "missions": sorted(rows, key=lambda r: r["seed"]),
        "samples": sum(r["samples"] for r in rows),
        "successful_missions": sum(r["success"] for r in rows),
    }
    path = out / "manifest.json"
    write_json_atomically(path, manifest, indent=1, sort_keys=True)
    return path


def _collect_one(args: tuple[CollectConfig, int]) -> dict[str, Any]:
    return collect_mission(*args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/collect.py", description=__doc__)
    parser.add_argument(
        "--scenario",
        type=Path,
        default=DEFAULT_SCENARIO,
        help="scenario YAML the missions are drawn from (default: scenarios/forest-d10-n8.yaml)",
    )
    parser.add_argument("--seeds", default="0-19", help="e.g. 0-19 or 0,3,5-7")
    parser.add_argument("--out", type=Path, required=True, help="folder for the mission files")
    parser.add_argument("--random", type=int, default=35, help="random labelled trajectories per sample")
    parser.add_argument("--n", type=int, default=None, help="number of drones (default: the scenario's)")
    parser.add_argument("--max-ticks", type=int, default=None, help="cut each mission short (tests)")
    parser.add_argument("--workers", type=int, default=1, help="missions flown in parallel processes")
    parser.add_argument("--force", action="store_true", help="redo seeds whose file exists")
    parser.add_argument(
        "--dagger", type=Path, default=None, help="DAgger: this checkpoint flies, the expert labels"
    )
    parser.add_argument(
        "--round", type=int, default=None, help="DAgger round recorded with the data (default 1)"
    )
    parser.add_argument(
        "--takeover-margin", type=float, default=0.3, help="DAgger: the expert takes over within this (m)"
    )
    parser.add_argument(
        "--guidance", choices=GUIDANCE_SCOPES, default="sensed", help="the expert's guide (see CollectConfig)"
    )
    parser.add_argument(
        "--corridor",
        type=float,
        default=None,
        metavar="CLEARANCE_M",
        help="DAgger: the learner keeps its plans inside its scan corridor with this clearance",
    )
    parser.add_argument(
        "--corridor-share",
        type=float,
        default=1.0,
        help="DAgger, with --corridor: the fraction of each return's distance the learner may claim",
    )
    parser.add_argument(
        "--guide-narrow",
        type=float,
        nargs="*",
        default=[],
        metavar="CLEARANCE_M",
        help="scan guidance: the narrower standoffs its guide may fall back on in a passage (the learner's"
        " --guide-narrow in train.py; default none)",
    )
    args = parser.parse_args(argv)
    try:
        seeds = list(parse_ranges(args.seeds, "--seeds"))
        ExpertConfig(guidance_scope=args.guidance, scan_guide_narrow_m=tuple(args.guide_narrow))
        load_scenario(args.scenario)
    except (ScenarioError, ValueError) as err:
        print(f"collect: {err}", file=sys.stderr)
        return 2
    if args.random < 1 or args.workers < 1:
        print("collect: --random and --workers must be >= 1", file=sys.stderr)
        return 2
    if args.dagger is not None and not args.dagger.is_file():
        print(f"collect: --dagger checkpoint not found: {args.dagger}", file=sys.stderr)
        return 2
    round_ = args.round if args.round is not None else (0 if args.dagger is None else 1)
    config = CollectConfig(
        args.scenario,
        args.out,
        args.random,
        args.n,
        args.max_ticks,
        args.force,
        args.guidance,
        args.dagger,
        round_,
        args.takeover_margin,
        args.corridor,
        args.corridor_share,
        tuple(args.guide_narrow),
    )
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    jobs = [(config, seed) for seed in seeds]
    bar = progress_bar(len(jobs), "collect", "mission")
    with multiprocessing.get_context("fork").Pool(args.workers) if args.workers > 1 else _Serial() as pool:
        for row in pool.imap_unordered(_collect_one, jobs):
            bar.update()
            rows.append(row)
            write_manifest(args.out, config, rows)  # after every mission: nothing lost on a stop
            state = "kept" if row["skipped"] else f"{row['wall_s']:.0f} s"
            angle = row.get("label_goal_angle_deg")
            turn = f" label-goal angle median {angle['median']:.1f} deg" if angle else ""
            if "takeovers" in row:
                turn += f" take-overs {row['takeovers']}/{row['learner_ticks']}"
            verdict = "SUCCESS" if row["success"] else ("FAIL" if row.get("completed", True) else "CUT SHORT")
            progress_line(
                bar,
                f"collect: seed {row['seed']}: {verdict} reached {row['reached']}"
                f" collisions {row['collisions']} samples {row['samples']}{turn} ({state})",
                file=sys.stdout,  # each finished mission's line stays on stdout
            )
    bar.close()
    total = sum(r["samples"] for r in rows)
    print(f"collect: {len(rows)} missions, {total} samples in {args.out}", flush=True)
    return 0


class _Serial:
    """The Pool interface, in this process (one worker)."""

    def __enter__(self) -> _Serial:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn, jobs):
        return map(fn, jobs)


if __name__ == "__main__":
    sys.exit(main())
