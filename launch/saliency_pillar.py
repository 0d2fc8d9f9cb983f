"""`python launch/saliency_pillar.py [--model NAME=PT ...] [--out FILE.png]`: the paper's two-drone
saliency figure (Fig. "saliency map in a scenario with two drones", ours against ours w/o GNN).

Flies scenarios/pillar-two-drones.yaml in process once per model (two drones whose straight lines cross
at a pillar) and, of the ticks where each drone's scan holds returns of the pillar and of the other drone,
at the one where both are nearest the pillar, draws both scans from above in one frame: drone 0's points
black, drone 1's blue, opacity = PointBackProp saliency (agent/policy/saliency.py), with the trajectories
they committed and the paths flown so far. Prints, per model and drone, the saliency's mean over the scan
and the shares of it on the pillar and on the other drone (the paper reads the balance between the two
drones off this figure).
Defaults: the shipped model and its w/o-GNN ablation (models/), each flown as `evaluate.py --planner
learned` flies it (agent/planners/settings.py: inside its default scan corridor).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.planners.base import DroneConfig
from agent.planners.settings import PlannerSettings, add_planner_args, settings_from_args
from agent.policy.saliency import scan_saliency
from comms.trajectory import control_points_from_q
from launch.evaluation.inprocess import run_inprocess
from launch.paths import ROOT
from world.collisions import ObstacleGeometry
from world.scenarios import Obstacle, Scenario, expand, load_scenario

SCENE = ROOT / "scenarios" / "pillar-two-drones.yaml"
DEFAULT_MODELS = (
    ("ours", ROOT / "models" / "forest-d10-n8.pt"),
    ("ours w/o GNN", ROOT / "models" / "forest-d10-n8-no_gnn.pt"),
)
COLOURS = ((0.0, 0.0, 0.0), (0.1, 0.35, 0.9))  # drone 0 black, drone 1 blue, as in the paper
ON_SURFACE_M = 0.05  # a return this close to a surface belongs to it


@dataclass
class Snapshot:
    """One tick of the flight, both drones: what each sensed and committed, and its saliency."""

    tick: int
    scans: dict[int, Any]
    plans: dict[int, np.ndarray]  # q per drone
    paths: dict[int, np.ndarray]  # positions flown so far per drone
    on_pillar: dict[int, np.ndarray]  # per drone, which of its returns are the pillar's
    on_other: dict[int, np.ndarray]  # ... and the other drone's
    saliency: dict[int, np.ndarray] | None = None


def fly(scenario: Scenario, settings: PlannerSettings) -> tuple[Snapshot | None, dict[str, Any], list[Any]]:
    """Fly the scene with one model's learned planner; of the ticks where each drone senses the pillar
    and the other, the one where both are nearest the pillar."""
    expanded = expand(scenario)
    drone = DroneConfig.from_scenario(scenario)
    planners: list[Any] = []  # LearnedPlanner, per drone

    def make(i: int) -> Any:
        planners.append(settings.build(drone, i, sim_time=True))
        return planners[-1]

    geometry = ObstacleGeometry.from_obstacles(expanded.obstacles)
    paths: dict[int, list[np.ndarray]] = {}
    chosen: list[Snapshot] = []

    def on_tick(world, scans, plans) -> None:
        for i, scan in scans.items():
            paths.setdefault(i, []).append(np.asarray(scan.position, float))
        if len(scans) < 2:
            return
        centers = np.asarray(world.obstacle_snapshot()["centers"], float)
        on_pillar, on_other = {}, {}
        for i, scan in scans.items():
            world_points = scan.position + scan.points
            on_pillar[i] = geometry.distances(world_points, centers)[:, 0] < ON_SURFACE_M
            on_other[i] = np.linalg.norm(world_points - scans[1 - i].position, axis=1) < (
                drone.radius + ON_SURFACE_M
            )
            if not (on_pillar[i].any() and on_other[i].any()):
                return
        chosen.append(
            Snapshot(
                scan.tick,
                dict(scans),
                {i: np.asarray(p.q, float) for i, p in plans.items()},
                {i: np.array(p) for i, p in paths.items()},
                on_pillar,
                on_other,
            )
        )

    result = run_inprocess(expanded, make, on_tick=on_tick)
    # The tick nearest the pillar: the farther of the two drones closest to its axis.
    pillar = np.asarray(expanded.obstacles[0].center[:2])
    nearest = min(
        chosen,
        key=lambda c: max(np.linalg.norm(s.position[:2] - pillar) for s in c.scans.values()),
        default=None,
    )
    return nearest, result, planners


def shares(snapshot: Snapshot) -> dict[int, dict[str, float]]:
    """Per drone: the saliency's mean, and the fraction of its mass on the pillar and on the other drone
    beside their fraction of the points."""
    out = {}
    for i in snapshot.scans:
        s = snapshot.saliency[i]
        on_pillar, on_other = snapshot.on_pillar[i], snapshot.on_other[i]
        total = max(float(s.sum()), 1e-12)
        out[i] = {
            "mean": float(s.mean()),
            "pillar_mass": float(s[on_pillar].sum() / total),
            "pillar_points": float(on_pillar.mean()),
            "other_mass": float(s[on_other].sum() / total),
            "other_points": float(on_other.mean()),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/saliency_pillar.py", description=__doc__)
    parser.add_argument(
        "--model",
        action="append",
        metavar="LABEL=PT",
        help="a model to draw, once per panel (default: the shipped model and its w/o-GNN ablation)",
    )
    parser.add_argument("--out", type=Path, default=Path("saliency-pillar.png"))
    add_planner_args(parser, omit=("planner", "checkpoint", "budget_s", "guidance"))  # the learned planner's
    args = parser.parse_args(argv)
    models = [tuple(m.split("=", 1)) for m in args.model] if args.model else DEFAULT_MODELS
    for label, path in models:
        if not Path(path).is_file():
            print(f"saliency_pillar: model {label!r}: {path} not found", file=sys.stderr)
            return 2
    scenario = load_scenario(SCENE)
    drone = DroneConfig.from_scenario(scenario)
    panels = []
    for label, path in models:
        try:
            settings = settings_from_args(args, drone, sim_time=True, planner="learned", checkpoint=str(path))
        except ValueError as err:
            print(f"saliency_pillar: model {label!r}: {err}", file=sys.stderr)
            return 2
        snapshot, result, planners = fly(scenario, settings)
        outcome = ", ".join(f"drone {a['id']} {a['status']}" for a in result["agents"])
        if snapshot is None:
            print(
                f"saliency_pillar: {label}: no tick where both drones sense the pillar and each other"
                f" ({outcome})"
            )
            return 1
        snapshot.saliency = {
            i: scan_saliency(planners[i].policy.model, scan.points) for i, scan in snapshot.scans.items()
        }
        for i, s in shares(snapshot).items():
            print(
                f"saliency_pillar: {label}, tick {snapshot.tick}, drone {i}: saliency mean {s['mean']:.2f};"
                f" pillar {100 * s['pillar_mass']:.0f} % of it on {100 * s['pillar_points']:.0f} % of the"
                f" points, the other drone {100 * s['other_mass']:.0f} % on {100 * s['other_points']:.0f} %"
            )
        print(f"saliency_pillar: {label}: {outcome}")
        panels.append((label, snapshot, outcome))
    _draw(args.out, panels, drone, scenario.obstacles[0])
    print(f"saliency_pillar: {args.out}")
    return 0


def _draw(path: Path, panels, drone: DroneConfig, pillar: Obstacle) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(6 * len(panels), 5.5), dpi=100)
    FigureCanvasAgg(fig)
    for n, (label, snapshot, outcome) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), n + 1)
        ax.add_patch(Circle(pillar.center[:2], pillar.radius, color="0.85", zorder=0, label="pillar"))
        for i, scan in snapshot.scans.items():
            colour = COLOURS[i % 2]
            world_points = scan.position + scan.points
            rgba = np.column_stack(
                [np.tile(colour, (len(world_points), 1)), 0.05 + 0.95 * snapshot.saliency[i]]
            )
            ax.scatter(world_points[:, 0], world_points[:, 1], c=rgba, s=7, linewidths=0, zorder=3)
            path_i = snapshot.paths[i]
            ax.plot(path_i[:, 0], path_i[:, 1], ":", color=colour, lw=1)
            cp = control_points_from_q(snapshot.plans[i]) + scan.position
            trajectory = drone.spline.evaluate(cp, np.linspace(0.0, drone.horizon, 30))
            ax.plot(trajectory[:, 0], trajectory[:, 1], "-", color=colour, lw=2.5, label=f"drone {i}: plan")
            ax.scatter([scan.position[0]], [scan.position[1]], color=colour, marker="o", s=50)
            ax.scatter([scan.goal[0]], [scan.goal[1]], color=colour, marker="*", s=90)
        ax.set_aspect("equal")
        ax.set_xlim(-6.5, 6.5)
        ax.set_ylim(-4.5, 4.5)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{label}, tick {snapshot.tick}\nopacity = saliency; {outcome}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


if __name__ == "__main__":
    sys.exit(main())
