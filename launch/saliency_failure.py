"""`python launch/saliency_failure.py --checkpoint PT --seed S [--out FILE.png]`: look at one failure of
a learned planner with PointBackProp (the paper's Algorithm 1, agent/policy/saliency.py).

Flies the seed in process (launch/evaluation/inprocess.py; the learned planner's flags and defaults as
`evaluate.py --planner learned` takes them: agent/planners/settings.py), takes the first drone
that collides, and at the tick before its collision draws, from above and from the side: its scan with
each point's saliency as opacity, the obstacle it then hit, the trajectory it committed and the
direction of its goal. With no collision it takes the first drone that timed out, at its last tick,
and the obstacle nearest to it then. Prints how much of the saliency fell on that obstacle's returns
against their share of the scan.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agent.planners.base import DroneConfig
from agent.planners.settings import add_planner_args, settings_from_args
from agent.policy.saliency import scan_saliency
from comms.trajectory import control_points_from_q
from launch.evaluation.inprocess import run_inprocess
from launch.paths import ROOT
from world.collisions import ObstacleGeometry
from world.scenarios import expand, load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/saliency_failure.py", description=__doc__)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "forest-d10-n8.yaml"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("saliency-failure.png"))
    add_planner_args(parser, omit=("planner", "checkpoint", "budget_s", "guidance"))  # the learned planner's
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    expanded = expand(scenario, seed=args.seed)
    drone = DroneConfig.from_scenario(scenario)
    try:
        settings = settings_from_args(args, drone, sim_time=True, planner="learned")
    except ValueError as err:
        print(f"saliency_failure: {err}", file=sys.stderr)
        return 2
    planners: list[Any] = []  # LearnedPlanner, per drone

    def make(i: int) -> Any:
        planners.append(settings.build(drone, i, sim_time=True))
        return planners[-1]

    history: dict[int, list[dict[str, Any]]] = {}

    def on_tick(world, scans, plans) -> None:
        centers = np.asarray(world.obstacle_snapshot()["centers"], float)
        for i, scan in scans.items():
            history.setdefault(i, []).append(
                {"tick": scan.tick, "scan": scan, "q": plans[i].q, "centers": centers}
            )

    result = run_inprocess(expanded, make, on_tick=on_tick)
    hits = [(c["t"], a["id"], c) for a in result["agents"] for c in a["collisions"]]
    hits = [h for h in hits if h[2]["with"].startswith("obstacle:")]
    geometry = ObstacleGeometry.from_obstacles(expanded.obstacles)
    if hits:
        t_hit, agent, hit = min(hits, key=lambda h: h[0])
        k = int(hit["with"].split(":")[1])
        record = [r for r in history[agent] if r["tick"] < hit["tick"]][-1]
        what = f"hit obstacle {k} at t = {t_hit:.2f} s"
    else:
        stuck = [a["id"] for a in result["agents"] if a["status"] == "timed_out"]
        if not stuck:
            print(f"saliency_failure: seed {args.seed}: no drone collided or timed out", file=sys.stderr)
            return 1
        agent = stuck[0]
        record = history[agent][-1]
        k = int(np.argmin(geometry.distances(record["scan"].position[None], record["centers"])[0]))
        t_hit = float(record["scan"].t)
        what = f"timed out; its last tick at t = {t_hit:.2f} s, obstacle {k} the nearest"
    scan = record["scan"]
    saliency = scan_saliency(planners[agent].policy.model, scan.points)
    on_hit = geometry.distances(scan.position + scan.points, record["centers"])[:, k] < 0.05
    top = saliency >= np.quantile(saliency, 0.8)
    share = float(on_hit.mean())
    share_top = float(on_hit[top].mean())
    mass = float(saliency[on_hit].sum() / max(saliency.sum(), 1e-12))
    print(
        f"saliency_failure: seed {args.seed}, drone {agent} {what};"
        f" its returns are {100 * share:.0f} % of the scan, {100 * share_top:.0f} % of the most salient"
        f" fifth, {100 * mass:.0f} % of the saliency"
    )
    _draw(args.out, scan, saliency, on_hit, record, expanded.obstacles[k], drone, agent, k, what)
    print(f"saliency_failure: {args.out}")
    return 0


def _draw(path, scan, saliency, on_hit, record, obstacle, drone, agent, k, what) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5), dpi=100)
    FigureCanvasAgg(fig)
    cp = control_points_from_q(record["q"])
    trajectory = drone.spline.evaluate(cp, np.linspace(0.0, drone.horizon, 30))
    goal = np.asarray(scan.goal) - np.asarray(scan.position)
    goal = goal / max(float(np.linalg.norm(goal)), 1e-9) * drone.sensing_range
    for n, (a, b, name) in enumerate(((0, 1, "top (x, y)"), (0, 2, "side (x, z)"))):
        ax = fig.add_subplot(1, 2, n + 1)
        colours = np.where(on_hit[:, None], [[0.85, 0.1, 0.1]], [[0.1, 0.3, 0.8]])
        rgba = np.column_stack([colours, 0.1 + 0.9 * saliency])
        ax.scatter(scan.points[:, a], scan.points[:, b], c=rgba, s=8, linewidths=0)
        ax.plot(trajectory[:, a], trajectory[:, b], "k-", lw=2, label="committed trajectory (1 s)")
        ax.annotate("", xy=(goal[a], goal[b]), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "g"})
        ax.plot([], [], "g-", label="goal direction")
        ax.scatter([0], [0], marker="x", c="k", s=60, label=f"drone {agent}")
        ax.scatter([], [], c=[[0.85, 0.1, 0.1]], s=8, label=f"returns of obstacle {k} ({obstacle.shape})")
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[a] + " offset (m)")
        ax.set_ylabel("xyz"[b] + " offset (m)")
        ax.set_title(f"{name}: opacity = saliency")
        ax.grid(alpha=0.3)
        if n == 0:
            ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"drone {agent}, tick {record['tick']} ({what})")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


if __name__ == "__main__":
    sys.exit(main())
