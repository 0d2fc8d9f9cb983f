"""A 3D view of a swarm run in Rerun: `python launch/viz.py --config RUN/monitor.json5 [--save FILE]`.

Needs the optional extra: `pip install -e .[viz]` (rerun-sdk; nothing else in the project imports it).

Live: one viewer process subscribes to the run's keys through the project's Bus (like launch/monitor.py,
with the run's subscribe-only monitor.json5, or `--connect ENDPOINT` for an --insecure run or a replay)
and logs what arrives into one Rerun recording: a spawned native viewer (`--spawn`, the default when no
other sink is named), an .rrd file (`--save`), or a viewer already running (`--viewer URL`). It stops
when the world publishes its result (the run is over), at Ctrl-C, or after `--duration` seconds.

Offline: `python launch/replay.py RUN/run.mcap --viz [--save out.rrd]` feeds the recording's messages
straight into the same viewer code (no router: every message, as fast as Rerun takes them; Rerun's own
timeline then plays, pauses and scrubs the run).

Why one subscribing process rather than every agent logging into a shared Rerun recording: it costs the
agents nothing (no rerun-sdk in their processes, no logging on their planning path, nothing more on
the 2-core machine per drone), it works unchanged on a replay (a replay is just another publisher),
and it needs only the subscribe-only credentials a run hands out to monitors, so a viewer cannot
publish into a run.

What it draws (entity paths in the recording; timelines `tick` and `sim_time`):

- `world/drones`: every drone's position from the world's poses (label: id, and status unless flying;
  dimmed once it stops flying); `world/paths/<id>/<k>`: the path flown so far, in pieces of
  `TRAIL_CHUNK_TICKS` ticks (so the recording grows linearly, and scrubbing back hides the future);
- `world/drones/<id>/scan`: the drone's LiDAR returns (the scan message's offsets plus its position);
- `world/drones/<id>/plan`: its committed trajectory (the traj message's B-spline, sampled with
  comms/trajectory.py); `world/goals/<id>`: its goal;
- `world/obstacles/{static,moving}/{spheres,boxes,cylinders}`: from the world's `obstacles` message
  (static ones logged once, moving ones every tick);
- `world/comms`: the communication graph: an edge between two flying drones within R of each other
  (R, the sensing range, is also the neighbour radius of the GNN: agent/planners/base.py), i.e. the
  neighbours a learned agent aggregates layer messages from (drawn from the poses, so also for the
  direct and expert planners, which send no layer messages);
- `events`: the world's events (collisions, breaches, goals reached, kills, losses), the launcher's kill
  notices and the result, as a text log.

Saliency: no process publishes PointBackProp saliency (no key of the wire contract carries it), so
scans are coloured by drone. `--saliency CHECKPOINT` computes it here, in the viewer, from each
received scan with that checkpoint's PointNet (agent/policy/saliency.py), and colours the points by it;
it shows what that network attends to in that scan, not a value an agent sent. An agent-published
saliency would plug in at `SwarmViz(saliency=...)`.
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from comms import keys
from comms.exit import run_then_exit
from comms.messages import AgentStatus, EventKind, MotionColumn, MotionKind, ObstacleShape, PlanStatus

ROOT = Path(__file__).resolve().parents[1]
APP_ID = "pcswarm"
INSTALL_HINT = "pip install -e .[viz]"
# launch/swarm.py's default scenario: a recording whose argv names no --scenario flew this one.
DEFAULT_SCENARIO = ROOT / "scenarios" / "default.yaml"
DEFAULT_RADIUS_M = 0.15  # the kinematic drone's d, when neither the run nor a scenario says
TRAJ_SAMPLES = 24  # points per drawn trajectory: 7 cubic pieces, smooth enough on screen
TRAIL_CHUNK_TICKS = 45  # 3 s at 15 Hz per piece of a flown path (see PathTrails)
# Sizes in screen points, not metres: at a scene scale of 20 m, a 15 cm drone or a 3 cm dot vanishes.
# Distances at the drone's true size d are launch/plot.py's job.
DRONE_UI_RADIUS = 5.0
SCAN_POINT_UI_RADIUS = 1.5
COMMS_UI_RADIUS = 1.0
QUEUE_SIZE = 4096  # messages between the Bus's delivery threads and the logging thread
# The kinds the view draws; layers and clock are not drawn (the graph is geometric, the time is in
# every message).
VIEW_KINDS = frozenset({"poses", "obstacles", "event", "result", "scan", "traj"})

# tab10, as matplotlib and launch/plot.py colour drones, so the two pictures agree.
PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)
STATIC_OBSTACLE_RGBA = (150, 150, 150, 255)
MOVING_OBSTACLE_RGBA = (230, 150, 60, 255)
COMMS_RGBA = (90, 200, 255, 200)


class VizUnavailable(RuntimeError):
    """rerun-sdk is not installed (the optional extra); the message says how to install it."""


def require_rerun() -> Any:
    """The rerun module, or VizUnavailable naming the extra to install."""
    try:
        import rerun
    except ImportError as err:
        raise VizUnavailable(
            f"the 3D view needs rerun-sdk, the project's optional 'viz' extra: {INSTALL_HINT} ({err})"
        ) from None
    return rerun


# --- message -> drawable conversions (numpy only: testable without rerun) ---------------------------


def drone_color(agent: int, alpha: int = 255) -> np.ndarray:
    """RGBA (4,) uint8 of a drone: tab10 by id."""
    return np.array([*PALETTE[int(agent) % len(PALETTE)], alpha], dtype=np.uint8)


def scan_points_world(msg: Mapping[str, Any]) -> np.ndarray:
    """(m, 3) float32 world positions of a scan's returns (the message holds offsets from the drone)."""
    points = np.asarray(msg["points"], dtype=np.float64).reshape(-1, 3)
    return (points + np.asarray(msg["position"], dtype=np.float64)[None, :]).astype(np.float32)


def saliency_colors(saliency: np.ndarray) -> np.ndarray:
    """(m, 4) uint8 colours for saliency values in [0, 1]: dark blue (0) through red to yellow (1)."""
    s = np.clip(np.nan_to_num(np.asarray(saliency, dtype=np.float64).reshape(-1), nan=0.0), 0.0, 1.0)
    stops = np.array([[20, 30, 110], [220, 40, 40], [255, 230, 60]], dtype=np.float64)
    x = s * (len(stops) - 1)
    lo = np.minimum(x.astype(int), len(stops) - 2)
    frac = (x - lo)[:, None]
    rgb = stops[lo] * (1 - frac) + stops[lo + 1] * frac
    return np.column_stack([np.round(rgb), np.full(len(s), 255)]).astype(np.uint8)


def sample_trajectory(msg: Mapping[str, Any], samples: int = TRAJ_SAMPLES) -> np.ndarray:
    """(samples, 3) positions along a traj message's clamped cubic B-spline, from t0 to t0 + duration."""
    from comms.trajectory import BSpline  # numpy + scipy: cheap, and the one evaluation the world uses

    cp = np.asarray(msg["control_points"], dtype=np.float64)
    spline = BSpline(horizon=float(msg["duration"]), n_control=cp.shape[0])
    return spline.evaluate(cp, np.linspace(0.0, float(msg["duration"]), samples))


def comm_edges(positions: np.ndarray, statuses: Iterable[str], radius: float) -> np.ndarray:
    """(E, 2) index pairs i < j of flying drones whose centres are within `radius` (m) of each other."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    flying = np.array([str(s) == AgentStatus.FLYING for s in statuses], dtype=bool)
    if len(flying) != len(p):
        raise ValueError(f"{len(p)} positions but {len(flying)} statuses")
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    near = (d <= radius) & flying[:, None] & flying[None, :]
    i, j = np.nonzero(np.triu(near, k=1))
    return np.column_stack([i, j]).astype(np.int64)


def z_to_axis_quaternions(axes: np.ndarray) -> np.ndarray:
    """(K, 4) quaternions (x, y, z, w) rotating +z onto each unit axis (Rerun's cylinders lie along z)."""
    a = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    a = np.where(norm > 1e-12, a / np.where(norm > 1e-12, norm, 1.0), [0.0, 0.0, 1.0])
    z = np.array([0.0, 0.0, 1.0])
    xyz = np.cross(np.broadcast_to(z, a.shape), a)
    w = 1.0 + a @ z
    q = np.column_stack([xyz, w])
    flipped = w < 1e-9  # the axis is -z: any half turn about a horizontal axis
    q[flipped] = [1.0, 0.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass
class ObstacleBatch:
    """Obstacles of one shape, static or moving: what one Rerun archetype draws."""

    shape: str  # "spheres" | "boxes" | "cylinders"
    moving: bool
    index: np.ndarray  # (k,) rows of the obstacles message
    centers: np.ndarray  # (k, 3)
    half_sizes: np.ndarray  # (k, 3): spheres [r, r, r], boxes their half sizes, cylinders [r, r, half_length]
    quaternions: np.ndarray  # (k, 4) xyzw; cylinders only (identity for the others)


_SHAPE_NAMES = {
    ObstacleShape.SPHERE: "spheres",
    ObstacleShape.BOX: "boxes",
    ObstacleShape.CYLINDER: "cylinders",
}


def obstacle_batches(msg: Mapping[str, Any]) -> list[ObstacleBatch]:
    """An obstacles message split by shape and by motion (sizes per comms/messages.py's layout)."""
    shapes = np.asarray(msg["shapes"], dtype=np.int64).reshape(-1)
    if shapes.size == 0:
        return []  # a scene without obstacles (empty-crossing)
    centers = np.asarray(msg["centers"], dtype=np.float64).reshape(-1, 3)
    sizes = np.asarray(msg["sizes"], dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(msg["axes"], dtype=np.float64).reshape(-1, 3)
    motion = np.asarray(msg["motion"], dtype=np.float64).reshape(len(shapes), -1)
    moving = motion[:, MotionColumn.CODE] != MotionKind.STATIC
    out = []
    for code, name in _SHAPE_NAMES.items():
        for is_moving in (False, True):
            idx = np.flatnonzero((shapes == int(code)) & (moving == is_moving))
            if not len(idx):
                continue
            s = sizes[idx]
            if code == ObstacleShape.SPHERE:
                half = np.repeat(s[:, :1], 3, axis=1)
            elif code == ObstacleShape.BOX:
                half = s.copy()
            else:
                half = np.column_stack([s[:, 0], s[:, 0], s[:, 1]])
            quats = (
                z_to_axis_quaternions(axes[idx])
                if code == ObstacleShape.CYLINDER
                else np.tile([0.0, 0.0, 0.0, 1.0], (len(idx), 1))
            )
            out.append(ObstacleBatch(name, is_moving, idx, centers[idx], half, quats))
    return out


def drone_labels(ids: Iterable[int], statuses: Iterable[str]) -> list[str]:
    """'3' for a flying drone, '3 reached' / '3 killed' / ... otherwise."""
    return [
        str(int(i)) if str(s) == AgentStatus.FLYING else f"{int(i)} {s}"
        for i, s in zip(ids, statuses, strict=True)
    ]


EVENT_LEVELS = {
    EventKind.COLLISION: "ERROR",
    EventKind.BREACH: "WARN",
    EventKind.KILLED: "WARN",
    EventKind.LOST: "WARN",
    EventKind.TIMEOUT: "WARN",
    EventKind.REACHED: "INFO",
    EventKind.HUNG: "WARN",
    EventKind.RESUMED: "INFO",
}


def event_text(key: str, msg: Mapping[str, Any]) -> tuple[str, str]:
    """(text, level) of an event message for the text log; the launcher's kill notices say so."""
    who = "launcher" if key == keys.LAUNCH_KILLS else "world"
    partner = f" with {msg['partner']}" if msg.get("partner") else ""
    detail = f": {msg['detail']}" if msg.get("detail") else ""
    text = f"t={float(msg['t']):.2f}s [{who}] drone {msg['agent']} {msg['kind']}{partner}{detail}"
    return text, EVENT_LEVELS.get(str(msg["kind"]), "INFO")


class PathTrails:
    """Each drone's flown path, kept as pieces of `chunk_ticks` poses.

    One growing strip per drone would re-log the whole path every tick (quadratic in the run's length);
    a piece is re-logged only while it grows, then stays as it was, and Rerun shows each entity's
    latest value: the whole path up to the time cursor.
    """

    def __init__(self, chunk_ticks: int = TRAIL_CHUNK_TICKS) -> None:
        if chunk_ticks < 2:
            raise ValueError(f"chunk_ticks must be >= 2, got {chunk_ticks}")
        self.chunk_ticks = chunk_ticks
        self._pieces: dict[int, list[np.ndarray]] = {}  # drone -> current piece's points
        self._index: Counter[int] = Counter()  # drone -> index of its current piece

    def add(self, agent: int, position: np.ndarray) -> tuple[int, np.ndarray]:
        """Append a pose; returns (piece index, that piece's points (n, 3)) to log."""
        piece = self._pieces.setdefault(agent, [])
        if len(piece) >= self.chunk_ticks:
            # The next piece starts at the last point of this one, so the drawn path has no gaps.
            self._index[agent] += 1
            piece[:] = piece[-1:]
        piece.append(np.asarray(position, dtype=np.float32).reshape(3))
        return self._index[agent], np.stack(piece)


# --- run geometry: the drone radius d and the communication radius R ------------------------------


def run_geometry(
    run_info: Mapping[str, Any] | None = None,
    scenario: str | Path | None = None,
    radius: float | None = None,
    comm_radius: float | None = None,
) -> tuple[float, float, str]:
    """(d, R, where R came from). Explicit values win; then the scenario file (given, or named by the
    recording's metadata; a recording made before it did names it on its command line, or flew
    swarm.py's default); then the recording's own fields; then the defaults."""
    from world.scenarios import ScenarioError, Sensing, load_scenario

    info = dict(run_info or {})
    source = "given"
    if scenario is None and info:
        scenario = info.get("scenario_file") or _scenario_from_argv(info.get("argv"))
    loaded = None
    if scenario is not None and (radius is None or comm_radius is None):
        path = Path(scenario)
        for candidate in (path, ROOT / path):
            try:
                loaded = load_scenario(candidate)
                break
            except (ScenarioError, OSError):
                continue
    if comm_radius is None:
        if "sensing_range" in info:
            comm_radius, source = float(info["sensing_range"]), "the recording"
        elif loaded is not None:
            comm_radius, source = float(loaded.sensing.range), f"scenario {loaded.name}"
        else:
            comm_radius, source = float(Sensing().range), "the default sensing range"
    if radius is None:
        if "radius" in info:
            radius = float(info["radius"])
        elif loaded is not None:
            radius = float(loaded.limits.radius)
        else:
            radius = DEFAULT_RADIUS_M
    return float(radius), float(comm_radius), source


def _scenario_from_argv(argv: Any) -> str:
    """The --scenario a recorded swarm.py command line named (swarm.py's default when none)."""
    args = [str(a) for a in argv] if isinstance(argv, list) else []
    for i, a in enumerate(args):
        if a == "--scenario" and i + 1 < len(args):
            return args[i + 1]
        if a.startswith("--scenario="):
            return a.split("=", 1)[1]
    return str(DEFAULT_SCENARIO)


# --- saliency computed in the viewer (the hook's one implementation) ------------------------------

Saliency = Callable[[int, Mapping[str, Any]], "np.ndarray | None"]


def saliency_from_checkpoint(path: str | Path) -> Saliency:
    """saliency(agent, scan message) -> (m,) values in [0, 1]: PointBackProp under the checkpoint's
    PointNet (agent/policy/saliency.py scan_saliency, as launch/saliency_failure.py computes it). torch is
    imported here, only when asked for."""
    from agent.policy.checkpoint import load_policy
    from agent.policy.saliency import scan_saliency

    model = load_policy(path)
    scan_saliency(model, np.zeros((1, 3)))  # ValueError now when the encoder is not a PointNet

    def saliency(agent: int, msg: Mapping[str, Any]) -> np.ndarray | None:
        points = np.asarray(msg["points"]).reshape(-1, 3)
        if not len(points):
            return None
        return scan_saliency(model, points)

    return saliency


# --- the viewer --------------------------------------------------------------------------------------


class SwarmViz:
    """Turns swarm messages into Rerun log calls on one recording stream.

    `handle(key, msg)` takes a decoded message from any source (a Bus subscription, a recording); call
    it from one thread (Rerun's time cursor is per thread).
    """

    def __init__(
        self,
        rec: Any,
        *,
        radius: float = DEFAULT_RADIUS_M,
        comm_radius: float = 4.0,
        scans: bool = True,
        saliency: Saliency | None = None,
    ) -> None:
        self.rr = require_rerun()
        self.rec = rec
        self.radius = float(radius)
        self.comm_radius = float(comm_radius)
        self.scans = scans
        self.saliency = saliency
        self.trails = PathTrails()
        self.counts: Counter[str] = Counter()  # messages drawn, per kind
        self._static_obstacles = False
        self._goals: set[int] = set()
        self._flying: dict[int, bool] = {}
        self._edges = 0
        self.last_tick = -1
        self.result: dict[str, Any] | None = None
        # World frame: z up, metres.
        rec.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _at(self, tick: int, t: float) -> None:
        if tick >= 0:
            self.rec.set_time("tick", sequence=int(tick))
        else:  # the launcher's notices belong to no world tick
            self.rec.disable_timeline("tick")
        self.rec.set_time("sim_time", duration=float(t))

    def handle(self, key: str, msg: Mapping[str, Any]) -> None:
        if key == keys.WORLD_POSES:
            self._poses(msg)
        elif key == keys.WORLD_OBSTACLES:
            self._obstacles(msg)
        elif key in (keys.WORLD_EVENTS, keys.LAUNCH_KILLS):
            self._event(key, msg)
        elif key == keys.WORLD_RESULT:
            self._result(msg)
        elif keys.is_agent_key(key):
            kind = keys.kind_for_key(key)
            if kind == "scan":
                self._scan(keys.parse_agent_id(key), msg)
            elif kind == "traj":
                self._traj(keys.parse_agent_id(key), msg)
            else:
                return
        else:
            return
        self.counts[keys.kind_for_key(key)] += 1

    def _poses(self, msg: Mapping[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        self._at(int(msg["tick"]), float(msg["t"]))
        self.last_tick = max(self.last_tick, int(msg["tick"]))
        ids = [int(i) for i in np.asarray(msg["ids"]).reshape(-1)]
        positions = np.asarray(msg["positions"], dtype=np.float32).reshape(-1, 3)
        statuses = [str(s) for s in msg["statuses"]]
        flying = [s == AgentStatus.FLYING for s in statuses]
        colors = np.stack([drone_color(i, 255 if f else 90) for i, f in zip(ids, flying, strict=True)])
        rec.log(
            "world/drones",
            rr.Points3D(
                positions,
                radii=rr.components.Radius.ui_points(DRONE_UI_RADIUS),
                colors=colors,
                labels=drone_labels(ids, statuses),
            ),
        )
        for agent, p, f in zip(ids, positions, flying, strict=True):
            if self._flying.get(agent, True) and not f:
                # It stopped (reached, collided, killed, lost): its last scan and plan are history.
                rec.log(f"world/drones/{agent}/scan", rr.Clear(recursive=False))
                rec.log(f"world/drones/{agent}/plan", rr.Clear(recursive=False))
            if self._flying.get(agent, True) or f:
                k, piece = self.trails.add(agent, p)
                rec.log(
                    f"world/paths/{agent}/{k}",
                    rr.LineStrips3D([piece], radii=0.02, colors=drone_color(agent, 200)),
                )
            self._flying[agent] = f
        edges = comm_edges(positions, statuses, self.comm_radius)
        if len(edges):
            rec.log(
                "world/comms",
                rr.LineStrips3D(
                    positions[edges], radii=rr.components.Radius.ui_points(COMMS_UI_RADIUS), colors=COMMS_RGBA
                ),
            )
        elif self._edges:
            rec.log("world/comms", rr.Clear(recursive=False))
        self._edges = len(edges)

    def _obstacles(self, msg: Mapping[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        self._at(int(msg["tick"]), float(msg["t"]))
        for b in obstacle_batches(msg):
            if not b.moving and self._static_obstacles:
                continue  # static obstacles do not move: logged once, for all time
            path = f"world/obstacles/{'moving' if b.moving else 'static'}/{b.shape}"
            color = MOVING_OBSTACLE_RGBA if b.moving else STATIC_OBSTACLE_RGBA
            # Indices (as the result file names them: obstacle:12) on hover only: 100 labels hide the scene.
            common = dict(
                colors=color, fill_mode="solid", labels=[str(i) for i in b.index], show_labels=False
            )
            if b.shape == "spheres":
                arch = rr.Ellipsoids3D(centers=b.centers, half_sizes=b.half_sizes, **common)
            elif b.shape == "boxes":
                arch = rr.Boxes3D(centers=b.centers, half_sizes=b.half_sizes, **common)
            else:
                arch = rr.Cylinders3D(
                    centers=b.centers,
                    radii=b.half_sizes[:, 0],
                    lengths=2 * b.half_sizes[:, 2],
                    quaternions=b.quaternions,
                    **common,
                )
            rec.log(path, arch, static=not b.moving)
        self._static_obstacles = True

    def _scan(self, agent: int, msg: Mapping[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        self._at(int(msg["tick"]), float(msg["t"]))
        if agent not in self._goals:
            self._goals.add(agent)
            goal = np.asarray(msg["goal"], dtype=np.float32).reshape(1, 3)
            rec.log(
                f"world/goals/{agent}",
                rr.Points3D(
                    goal,
                    radii=2 * self.radius,
                    colors=drone_color(agent, 120),
                    labels=[f"goal {agent}"],
                    show_labels=False,  # on hover: eight more labels would hide the drones' own
                ),
                static=True,
            )
        if not self.scans:
            return
        points = scan_points_world(msg)
        values = self.saliency(agent, msg) if self.saliency is not None else None
        colors = saliency_colors(values) if values is not None else drone_color(agent, 160)
        rec.log(
            f"world/drones/{agent}/scan",
            rr.Points3D(points, radii=rr.components.Radius.ui_points(SCAN_POINT_UI_RADIUS), colors=colors),
        )

    def _traj(self, agent: int, msg: Mapping[str, Any]) -> None:
        rr, rec = self.rr, self.rec
        self._at(int(msg["tick"]), float(msg["t0"]))
        status = str(msg["status"])
        rec.log(
            f"world/drones/{agent}/plan",
            rr.LineStrips3D(
                [sample_trajectory(msg)],
                radii=0.025,
                colors=drone_color(agent),
                labels=None if status == PlanStatus.OK else [status],
            ),
        )

    def _event(self, key: str, msg: Mapping[str, Any]) -> None:
        self._at(int(msg["tick"]), float(msg["t"]))
        text, level = event_text(key, msg)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def _result(self, msg: Mapping[str, Any]) -> None:
        import json

        try:
            result = json.loads(msg["json"])
        except ValueError:
            return
        self.result = result
        t = float(result.get("t_end") or 0.0)
        self._at(int(result.get("ticks") or self.last_tick), t)
        agents = result.get("agents") or []
        reached = sum(bool(a.get("reached")) for a in agents)
        text = (
            f"t={t:.2f}s result: {'success' if result.get('success') else 'failure'},"
            f" {reached}/{len(agents)} drones reached their goals"
        )
        self.rec.log("events", self.rr.TextLog(text, level="INFO" if result.get("success") else "WARN"))


def blueprint() -> Any:
    """The layout: the 3D scene beside the event log, the timeline on sim time."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="swarm"),
            rrb.TextLogView(origin="events", name="events"),
            column_shares=[4, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time"),
    )


def open_stream(
    save: str | Path | None = None,
    spawn: bool = False,
    viewer: str | None = None,
    recording_id: str | None = None,
) -> Any:
    """A Rerun recording stream logging to each sink asked for: a spawned viewer, an .rrd file, a
    viewer already running at `viewer` (a rerun+http://.../proxy URL). No sink at all: spawn."""
    rr = require_rerun()
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    # The timelines are the run's own (tick, sim_time); the SDK's wall-clock and call-count ones
    # would only say when this process logged.
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    sinks = []
    if spawn or (save is None and viewer is None):
        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            raise VizUnavailable(
                "no display to open a Rerun viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set):"
                " --save FILE.rrd writes the view to open elsewhere with `rerun FILE.rrd`"
            )
        try:
            # The viewer binary ships in the wheel, beside this interpreter: found even when the
            # venv's bin/ is not on PATH. It listens on its default port; the sink connects to it.
            rr.spawn(connect=False, executable_path=_viewer_executable(), recording=rec)
        except RuntimeError as err:
            first = (str(err).strip().splitlines() or [""])[0]
            raise VizUnavailable(
                f"cannot start the Rerun viewer ({first}); --save FILE.rrd writes the view to open"
                " later with `rerun FILE.rrd`"
            ) from None
        sinks.append(rr.GrpcSink())
    if viewer is not None:
        sinks.append(rr.GrpcSink(viewer))
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    return rec


def _viewer_executable() -> str | None:
    """The `rerun` viewer next to this Python (a venv's bin/), else whichever is on PATH."""
    import shutil

    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.is_file() else shutil.which("rerun")


def close_stream(rec: Any, timeout_s: float = 20.0) -> bool:
    """Flush everything logged into the sinks (the .rrd is complete after this); False, with a line on
    stderr, when a viewer sink could not take it (closed, or never reachable)."""
    try:
        rec.flush(timeout_sec=timeout_s)
        return True
    except RuntimeError as err:
        print(f"viz: not everything reached the viewer: {err}", file=sys.stderr)
        return False
    finally:
        rec.disconnect()


# --- sources -----------------------------------------------------------------------------------------


def view_recording(
    path: str | Path,
    viz: SwarmViz,
    allow_truncated: bool = False,
    stop: threading.Event | None = None,
    until_s: float | None = None,
) -> int:
    """Feed a recording's drawable messages into `viz`, in file order (up to sim time `until_s`, if
    given); returns how many were drawn. Messages invalid on the wire are skipped, as a live
    subscriber would drop them."""
    from comms.codec import MessageError
    from comms.recording import iter_messages

    n = 0
    for m in iter_messages(path, kinds=VIEW_KINDS, allow_truncated=allow_truncated):
        if stop is not None and stop.is_set():
            break
        try:
            msg = m.decode()
        except (MessageError, ValueError):
            continue
        t = msg.get("t", msg.get("t0"))
        if until_s is not None and t is not None and float(t) > until_s:
            break
        viz.handle(m.key, msg)
        n += 1
    return n


@dataclass
class LiveStats:
    drawn: int = 0
    dropped: int = 0  # messages the logging thread could not keep up with (queue full)
    got_result: bool = False


SUBSCRIBED_LINE = "viz: subscribed to the run's keys"


def view_live(
    opts: Any,
    viz: SwarmViz,
    until_result: bool = True,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    quiet: bool = False,
) -> LiveStats:
    """Subscribe to the run's drawable keys through the project's Bus and draw what arrives until the
    world's result (unless `until_result` is False), `duration_s`, or `stop`."""
    from comms.bus import Bus

    stop = stop or threading.Event()
    stats = LiveStats()
    inbox: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue(QUEUE_SIZE)

    def offer(key: str, msg: dict[str, Any]) -> None:
        # On a Bus delivery thread: never block it (Rerun logging happens on the caller's thread).
        try:
            inbox.put_nowait((key, msg))
        except queue.Full:
            stats.dropped += 1

    deadline = None if duration_s is None else time.monotonic() + duration_s
    warned_at = time.monotonic() + 5.0
    with Bus(opts, name="viz") as bus:
        for kind, key_expr in (
            ("poses", keys.WORLD_POSES),
            ("obstacles", keys.WORLD_OBSTACLES),
            ("event", keys.WORLD_EVENTS),
            ("event", keys.LAUNCH_KILLS),
            ("result", keys.WORLD_RESULT),
            ("scan", keys.ALL_SCANS),
            ("traj", keys.ALL_TRAJS),
        ):
            bus.subscribe(kind, key_expr, offer)
        # swarm.py --viz waits for this line before it starts the world, so the view misses nothing.
        print(SUBSCRIBED_LINE, flush=True)
        while not stop.is_set():
            if deadline is not None and time.monotonic() > deadline:
                break
            try:
                key, msg = inbox.get(timeout=0.1)
            except queue.Empty:
                if not quiet and stats.drawn == 0 and time.monotonic() > warned_at:
                    print(
                        "viz: nothing received yet (is a swarm or a replay running there?)", file=sys.stderr
                    )
                    warned_at = float("inf")
                continue
            viz.handle(key, msg)
            stats.drawn += 1
            if key == keys.WORLD_RESULT:
                stats.got_result = True
                if until_result:
                    break
        # What already arrived is drawn too; the subscriptions close with the Bus.
        while True:
            try:
                key, msg = inbox.get_nowait()
            except queue.Empty:
                break
            viz.handle(key, msg)
            stats.drawn += 1
    return stats


# --- command line ------------------------------------------------------------------------------------


def add_viewer_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Where the view goes and what it draws: shared by this script and launch/replay.py --viz."""
    g = parser.add_argument_group("3D view (rerun-sdk, the 'viz' extra)")
    g.add_argument("--save", metavar="FILE.rrd", default=None, help="write the view into a Rerun .rrd file")
    g.add_argument(
        "--spawn",
        action="store_true",
        help="open a native Rerun viewer (the default when neither --save nor --viewer is given)",
    )
    g.add_argument(
        "--viewer",
        metavar="URL",
        default=None,
        help="log into a Rerun viewer already running, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    g.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario YAML of the run, for R and d (default: the one a recording names, else the defaults)",
    )
    g.add_argument(
        "--comm-radius", type=float, default=None, metavar="R", help="edges of the communication graph, m"
    )
    g.add_argument("--radius", type=float, default=None, metavar="D", help="drone radius d, m")
    g.add_argument("--no-scans", action="store_true", help="leave the LiDAR scans out (a smaller .rrd)")
    g.add_argument(
        "--saliency",
        metavar="CHECKPOINT",
        default=None,
        help="colour scan points by PointBackProp saliency, computed in the viewer with this policy",
    )
    return parser


def make_viz(args: argparse.Namespace, run_info: Mapping[str, Any] | None = None) -> tuple[Any, SwarmViz]:
    """(recording stream, SwarmViz) from add_viewer_args' flags; VizUnavailable without the extra,
    ValueError / FileNotFoundError for a bad flag or checkpoint."""
    for name in ("comm_radius", "radius"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if args.scenario is not None and not Path(args.scenario).is_file():
        raise FileNotFoundError(f"--scenario {args.scenario}: no such file")
    require_rerun()
    radius, comm_radius, source = run_geometry(run_info, args.scenario, args.radius, args.comm_radius)
    saliency = None
    if args.saliency is not None:
        try:
            saliency = saliency_from_checkpoint(args.saliency)
        except ImportError as err:
            raise ValueError(f"--saliency needs torch and the policy code: {err}") from None
        except Exception as err:  # CheckpointError, a non-PointNet encoder: say which file and why
            raise ValueError(f"--saliency {args.saliency}: {err}") from None
    rec = open_stream(args.save, args.spawn, args.viewer)
    viz = SwarmViz(rec, radius=radius, comm_radius=comm_radius, scans=not args.no_scans, saliency=saliency)
    print(
        f"viz: drone radius d = {radius:g} m, communication radius R = {comm_radius:g} m ({source})",
        flush=True,
    )
    return rec, viz


def main(argv: list[str] | None = None) -> int:
    from comms.session import ZenohOptions, add_zenoh_args

    parser = argparse.ArgumentParser(
        prog="launch/viz.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_zenoh_args(parser)
    add_viewer_args(parser)
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop after this long (default: at the result)",
    )
    parser.add_argument(
        "--keep-going",
        action="store_true",
        help="do not stop at the world's result (e.g. for several replays)",
    )
    args = parser.parse_args(argv)
    opts = ZenohOptions.from_args(args)
    try:
        opts.require_endpoints()
    except ValueError as err:
        print(f"viz: {err}", file=sys.stderr)
        return 2
    try:
        rec, viz = make_viz(args)
    except (VizUnavailable, ValueError, FileNotFoundError) as err:
        print(f"viz: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())  # finish the .rrd rather than die mid-write
    try:
        stats = view_live(opts, viz, until_result=not args.keep_going, duration_s=args.duration, stop=stop)
    except ConnectionError as err:
        print(f"viz: {err}", file=sys.stderr)
        return 1
    finally:
        close_stream(rec)
    print(
        f"viz: drew {stats.drawn} messages {dict(sorted(viz.counts.items()))}"
        + (f", {stats.dropped} dropped (the viewer fell behind)" if stats.dropped else "")
        + (f"; wrote {args.save}" if args.save else ""),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    run_then_exit(main)  # no interpreter finalization: it races Zenoh's native threads
