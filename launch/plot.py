"""Pictures of a recorded run: `python launch/plot.py RUN_FOLDER` (or RUN_FOLDER/run.mcap).

Writes into RUN_FOLDER/plots/:

- `trajectories.png`: top (x-y) and side (x-z) views of every drone's flown path (from the world's
  poses, one point per tick) with the obstacles (drawn where they were at the start; a moving
  obstacle's path as a dotted line), starts, goals, collisions and kills.
- `distances.png`: per drone, over sim time, the distance from its centre to the nearest obstacle
  surface and to the nearest other drone's centre, with the 2d margin line (d = drone radius: a
  drone-drone contact is a centre distance under 2d, an obstacle breach a surface distance under 2d,
  an obstacle contact under d), collisions, kills and losses marked on the time axis.

The run must have been recorded (launch/swarm.py records by default, not with `--no-record`: result.json
alone holds no per-tick positions). Distances use the world's own formulas (world/collisions.py) on the
recorded obstacle poses, so they agree with the result file's minimum distances at tick resolution.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from comms import keys
from comms.messages import AgentStatus, ObstacleShape
from comms.recording import RecordingError, find_recording, read_recording
from world.collisions import ObstacleGeometry

DEFAULT_RADIUS_M = 0.15  # the kinematic drone's d, for recordings without run metadata
PLOT_KINDS = frozenset({"poses", "obstacles", "event"})


@dataclass
class RunData:
    """What the plots need, as arrays over the T recorded ticks and N drones."""

    name: str
    t: np.ndarray  # (T,) sim time of each poses message
    positions: np.ndarray  # (T, N, 3)
    statuses: np.ndarray  # (T, N) of AgentStatus strings
    obstacle_shapes: np.ndarray  # (K,) ObstacleShape codes
    obstacle_sizes: np.ndarray  # (K, 3), layout of the obstacles message
    obstacle_axes: np.ndarray  # (K, 3)
    obstacle_centers: np.ndarray  # (T, K, 3): at each poses tick (the latest obstacles message)
    events: list[dict[str, Any]]  # world events and launcher kill notices, in time order
    radius: float
    starts: np.ndarray  # (N, 3)
    goals: np.ndarray  # (N, 3)
    collisions: list[dict[str, Any]]  # result.json's: agent, t, with ("agent:3" / "obstacle:12"), distance
    # result.json's injected faults (swarm.py --stop, --partition, --kill-world, ...): kind, t, agent, detail
    faults: list[dict[str, Any]] = field(default_factory=list)


def load_run(run: str | Path, radius: float | None = None, allow_truncated: bool = False) -> RunData:
    """Read a run's recording (and its result.json where present) into arrays."""
    path = find_recording(run)
    rec = read_recording(path, kinds=PLOT_KINDS, allow_truncated=allow_truncated)
    info = rec.run_info()
    pose_recs = [(m.log_time_ns, msg) for m, msg in rec.of_kind("poses", keys.WORLD_POSES)]
    if not pose_recs:
        raise RecordingError(
            f"{path}: the recording holds no world poses ({keys.WORLD_POSES}): nothing to plot"
        )
    n = max(len(msg["ids"]) for _, msg in pose_recs)
    pose_recs = [(lt, msg) for lt, msg in pose_recs if len(msg["ids"]) == n]
    poses = [msg for _, msg in pose_recs]
    pose_times = [lt for lt, _ in pose_recs]
    t = np.array([p["t"] for p in poses])
    positions = np.stack([p["positions"] for p in poses])
    statuses = np.array([list(p["statuses"]) for p in poses], dtype=object)

    # The obstacles message of a tick precedes that tick's poses; hold the latest one for each pose.
    obstacle_msgs = [(m.log_time_ns, msg) for m, msg in rec.of_kind("obstacles", keys.WORLD_OBSTACLES)]
    if obstacle_msgs:
        first = obstacle_msgs[0][1]
        shapes, sizes, axes = first["shapes"], first["sizes"], first["axes"]
        stamps = np.array([lt for lt, _ in obstacle_msgs])
        centers_all = [msg["centers"] for _, msg in obstacle_msgs]
        k = len(shapes)
        idx = np.clip(np.searchsorted(stamps, np.array(pose_times), side="right") - 1, 0, len(stamps) - 1)
        centers = np.stack(
            [centers_all[i] if len(centers_all[i]) == k else centers_all[0] for i in idx]
        ).reshape(len(t), k, 3)
    else:
        shapes, sizes, axes = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
        centers = np.zeros((len(t), 0, 3))

    events = [dict(msg, key=m.key) for m, msg in rec.of_kind("event")]
    events.sort(key=lambda e: e["t"])
    starts, goals = positions[0].copy(), positions[-1].copy()
    collisions: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    result_path = path.parent / "result.json"
    if result_path.is_file():
        try:
            result = json.loads(result_path.read_text())
            faults = [f for f in result.get("faults", []) if isinstance(f.get("t"), int | float)]
            agents = result["agents"]
            starts = np.array([a["start"] for a in agents], dtype=float)
            goals = np.array([a["goal"] for a in agents], dtype=float)
            collisions = [dict(c, agent=a["id"]) for a in agents for c in a.get("collisions", [])]
        except (ValueError, KeyError, TypeError):
            pass  # a partial result: starts and goals from the poses, no contact distances
    if radius is None:
        radius = float(info.get("radius", DEFAULT_RADIUS_M))
    return RunData(
        name=str(info.get("scenario", path.parent.name)),
        t=t,
        positions=positions,
        statuses=statuses,
        obstacle_shapes=np.asarray(shapes),
        obstacle_sizes=np.asarray(sizes, dtype=float),
        obstacle_axes=np.asarray(axes, dtype=float),
        obstacle_centers=centers,
        events=events,
        radius=radius,
        starts=starts,
        goals=goals,
        collisions=collisions,
        faults=faults,
    )


def geometry(data: RunData) -> ObstacleGeometry:
    """The world's distance functions for the recorded obstacles (sizes as the obstacles message)."""
    return ObstacleGeometry.from_message(data.obstacle_shapes, data.obstacle_sizes, data.obstacle_axes)


def present_mask(statuses: np.ndarray) -> np.ndarray:
    """(T, N): the drone is in the world. A collided drone leaves it at once (as in world/sim.py: its
    wreck takes part in nothing); the contact itself is drawn from the result file's collisions. Killed
    and lost drones stay: their trackers fly on, blind, and others can still hit them."""
    return statuses != str(AgentStatus.COLLIDED)


def distances(data: RunData) -> tuple[np.ndarray, np.ndarray]:
    """(T, N) each: centre to the nearest obstacle surface, centre to the nearest other present drone's
    centre; NaN where the drone is absent or there is nothing to be near."""
    present = present_mask(data.statuses)
    geo = geometry(data)
    steps, n = present.shape
    d_obs = np.full((steps, n), np.nan)
    if geo.n:
        for k in range(steps):
            d_obs[k] = geo.distances(data.positions[k], data.obstacle_centers[k]).min(axis=1)
    diff = data.positions[:, :, None, :] - data.positions[:, None, :, :]
    pair = np.linalg.norm(diff, axis=-1)
    both = present[:, :, None] & present[:, None, :]
    pair[~both] = np.inf
    pair[:, np.arange(n), np.arange(n)] = np.inf
    d_agent = pair.min(axis=2)
    d_agent[~np.isfinite(d_agent)] = np.nan
    d_obs[~present] = np.nan
    return d_obs, d_agent


# --- drawing -------------------------------------------------------------------------------------------

EVENT_STYLE = {
    "collision": dict(color="tab:red", linestyle=":"),
    "killed": dict(color="black", linestyle="--"),
    "lost": dict(color="tab:gray", linestyle="--"),
    "hung": dict(color="tab:orange", linestyle="-."),  # braked by the world: no commit came
}


def _obstacle_patch(ax: Any, shape: int, center: np.ndarray, size: np.ndarray, axis: np.ndarray, dims: tuple):
    """Draw one obstacle's silhouette projected onto the plane of `dims` (e.g. (0, 1): x-y)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    c2 = center[list(dims)]
    style = dict(facecolor="0.6", edgecolor="0.3", alpha=0.5, linewidth=0.5)
    if shape == ObstacleShape.SPHERE:
        ax.add_patch(Circle(c2, size[0], **style))
    elif shape == ObstacleShape.BOX:
        half = size[list(dims)]
        ax.add_patch(Rectangle(c2 - half, 2 * half[0], 2 * half[1], **style))
    else:  # cylinder: a rectangle along the projected axis, a disc when seen end-on
        r, h = size[0], size[1]
        a2 = axis[list(dims)]
        la = float(np.linalg.norm(a2))
        if la < 1e-6:
            ax.add_patch(Circle(c2, r, **style))
            return
        u = a2 / la
        nrm = np.array([-u[1], u[0]])
        half_len = h * la + r * np.sqrt(max(0.0, 1 - la * la))  # the caps' extent when tilted
        corners = [c2 + s1 * half_len * u + s2 * r * nrm for s1, s2 in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
        ax.add_patch(Polygon(np.array(corners), closed=True, **style))


def _event_label(e: dict[str, Any]) -> str:
    partner = f" / {e['partner']}" if e.get("partner") else ""
    return f"{e['kind']} {e['agent']}{partner}"


def _time_events(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Events worth a line on the time axis: collisions, kills (the world's; the launcher's notice
    when the world recorded none), losses, hangs. One line per (kind, agent)."""
    world_kills = {e["agent"] for e in events if e["kind"] == "killed" and e.get("key") == keys.WORLD_EVENTS}
    out, seen = [], set()
    for e in events:
        if e["kind"] not in EVENT_STYLE:
            continue
        if e.get("key") == keys.LAUNCH_KILLS and e["agent"] in world_kills:
            continue
        tag = (e["kind"], e["agent"])
        if tag not in seen:
            seen.add(tag)
            out.append(e)
    return out


def fault_spans(faults: list[dict[str, Any]], t_end: float) -> list[dict[str, Any]]:
    """The injected faults other than kills (those are world events already) as shaded spans of sim
    time: a stop until its cont, a partition until its heal, the world's kill to the end; a fault whose
    end never came runs to `t_end`."""
    spans: list[dict[str, Any]] = []
    open_at: dict[tuple[str, Any], dict[str, Any]] = {}
    ends = {"cont": "stop", "heal": "partition"}
    for f in sorted(faults, key=lambda f: f["t"]):
        kind = f.get("kind")
        if kind in ("stop", "partition"):
            key = (kind, f.get("agent") if kind == "stop" else f.get("detail"))
            label = f"{kind} {f.get('agent', '')}".strip() if kind == "stop" else str(f.get("detail", kind))
            open_at[key] = {"from": float(f["t"]), "to": t_end, "label": label}
            spans.append(open_at[key])
        elif kind in ends:
            key = (ends[kind], f.get("agent") if kind == "cont" else f.get("detail"))
            if key in open_at:
                open_at.pop(key)["to"] = float(f["t"])
        elif kind == "kill_world":
            spans.append({"from": float(f["t"]), "to": t_end, "label": "world killed"})
    return spans


def plot_trajectories(data: RunData, out: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    n = data.positions.shape[1]
    colors = [f"C{i % 10}" for i in range(n)]
    # A collided drone's path ends where its wreck lies (the pose of its collision tick).
    collided = data.statuses == str(AgentStatus.COLLIDED)
    drawn = ~np.vstack([np.zeros((1, n), bool), collided[:-1]])
    views = (("top view (x-y)", (0, 1), ("x (m)", "y (m)")), ("side view (x-z)", (0, 2), ("x (m)", "z (m)")))
    for ax, (title, dims, labels) in zip(axes, views, strict=True):
        for k in range(len(data.obstacle_shapes)):
            _obstacle_patch(
                ax,
                int(data.obstacle_shapes[k]),
                data.obstacle_centers[0, k],
                data.obstacle_sizes[k],
                data.obstacle_axes[k],
                dims,
            )
            path = data.obstacle_centers[:, k][:, list(dims)]
            if np.ptp(path, axis=0).max(initial=0.0) > 1e-6:  # a moving obstacle: its path
                ax.plot(path[:, 0], path[:, 1], ":", color="0.4", linewidth=0.8)
        for i in range(n):
            p = data.positions[drawn[:, i], i][:, list(dims)]
            ax.plot(p[:, 0], p[:, 1], "-", color=colors[i], linewidth=1.2, label=f"drone {i}")
            ax.plot(*data.starts[i, list(dims)], "o", color=colors[i], markersize=5)
            ax.plot(*data.goals[i, list(dims)], "*", color=colors[i], markersize=9, markeredgecolor="k")
        for e in _time_events(data.events):
            k = int(np.clip(np.searchsorted(data.t, e["t"]), 0, len(data.t) - 1))
            where = data.positions[k, e["agent"]][list(dims)]
            marker = {"collision": "X", "killed": "s", "lost": "D", "hung": "v"}[e["kind"]]
            color = EVENT_STYLE[e["kind"]]["color"]
            ax.plot(*where, marker, color=color, markersize=9, markeredgecolor="w")
        ax.set_title(title)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    handles, names = axes[0].get_legend_handles_labels()
    if n <= 20:
        axes[1].legend(handles, names, loc="best", fontsize="small")
    fig.suptitle(
        f"{data.name}: {n} drones, {len(data.obstacle_shapes)} obstacles"
        "  (o start, * goal, X collision, ■ kill, ◆ lost)"
    )
    path = out / "trajectories.png"
    fig.savefig(path, dpi=110)
    return path


def plot_distances(data: RunData, out: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d_obs, d_agent = distances(data)
    fig = Figure(figsize=(12, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_obs, ax_agent = fig.subplots(2, 1, sharex=True)
    n = data.positions.shape[1]
    for i in range(n):
        ax_obs.plot(data.t, d_obs[:, i], color=f"C{i % 10}", linewidth=1.0, label=f"drone {i}")
        ax_agent.plot(data.t, d_agent[:, i], color=f"C{i % 10}", linewidth=1.0, label=f"drone {i}")
    d = data.radius
    ax_obs.axhline(
        2 * d, color="tab:orange", linestyle="--", linewidth=1.2, label=f"2d margin ({2 * d:.2f} m)"
    )
    ax_obs.axhline(d, color="tab:red", linestyle="-", linewidth=0.8, label=f"contact d ({d:.2f} m)")
    ax_agent.axhline(
        2 * d, color="tab:red", linestyle="--", linewidth=1.2, label=f"2d: contact ({2 * d:.2f} m)"
    )
    for ax in (ax_obs, ax_agent):
        for e in _time_events(data.events):
            ax.axvline(e["t"], linewidth=1.0, **EVENT_STYLE[e["kind"]])
        ax.grid(alpha=0.3)
    for c in data.collisions:  # the contact, measured by the world between ticks
        ax = ax_agent if str(c["with"]).startswith("agent:") else ax_obs
        ax.plot(c["t"], c["distance"], "X", color=f"C{c['agent'] % 10}", markersize=9, markeredgecolor="k")
    # Inside an obstacle the distance is negative (a killed drone flies on, blind): keep it in view.
    lowest = np.nanmin(d_obs) if np.isfinite(d_obs).any() else 0.0
    ax_obs.set_ylim(bottom=min(0.0, float(lowest) * 1.1))
    # Drones are metres apart most of the time: a log scale keeps the 2d line readable beside that.
    if np.isfinite(d_agent).any() and np.nanmax(d_agent) > 10 * 2 * d:
        ax_agent.set_yscale("log")
    else:
        ax_agent.set_ylim(bottom=0.0)
    for span in fault_spans(data.faults, float(data.t[-1]) if len(data.t) else 0.0):
        for ax in (ax_obs, ax_agent):
            ax.axvspan(span["from"], span["to"], color="tab:purple", alpha=0.12, linewidth=0)
        ax_obs.annotate(
            span["label"],
            (span["from"], 0.02),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="bottom",
            ha="left",
            fontsize="x-small",
            color="tab:purple",
        )
    for e in _time_events(data.events):
        ax_obs.annotate(
            _event_label(e),
            (e["t"], 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize="x-small",
            color=EVENT_STYLE[e["kind"]]["color"],
        )
    if not np.isfinite(d_obs).any():
        ax_obs.text(0.5, 0.5, "no obstacles", transform=ax_obs.transAxes, ha="center", color="0.4")
        ax_obs.set_ylim(0.0, 3 * d)
    ax_obs.set_ylabel("to nearest obstacle surface (m)")
    ax_agent.set_ylabel("to nearest drone centre (m)")
    ax_agent.set_xlabel("sim time (s)")
    for ax in (ax_obs, ax_agent):
        handles, names = ax.get_legend_handles_labels()
        keep = [(h, s) for h, s in zip(handles, names, strict=True) if n <= 12 or not s.startswith("drone")]
        if keep:
            ax.legend(*zip(*keep, strict=True), loc="upper right", fontsize="x-small", ncol=2)
    fig.suptitle(
        f"{data.name}: distances per drone (d = {d:.2f} m); dashed/dotted lines: kills, collisions;"
        " shaded: injected faults"
    )
    path = out / "distances.png"
    fig.savefig(path, dpi=110)
    return path


def plot_run(
    run: str | Path, out: str | Path | None = None, radius: float | None = None, allow_truncated: bool = False
) -> list[Path]:
    """Write the run's PNGs (into RUN/plots unless `out`); returns their paths."""
    data = load_run(run, radius=radius, allow_truncated=allow_truncated)
    run_dir = find_recording(run).parent
    out_dir = Path(out) if out is not None else run_dir / "plots"
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot_trajectories(data, out_dir), plot_distances(data, out_dir)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="launch/plot.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run", help="a run folder written by launch/swarm.py --record, or its run.mcap")
    parser.add_argument("--out", default=None, help="folder for the PNGs (default: RUN/plots)")
    parser.add_argument(
        "--radius", type=float, default=None, help="drone radius d in m (default: the recording's)"
    )
    parser.add_argument("--allow-truncated", action="store_true", help="plot a recording left unfinished")
    args = parser.parse_args(argv)
    try:
        paths = plot_run(args.run, args.out, args.radius, args.allow_truncated)
    except RecordingError as e:
        print(f"plot: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(f"plot: wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
