"""The 3D view's scene: swarm messages turned into Rerun log calls on one recording stream (`SwarmViz`),
whatever their source (a live subscription, launch/viewing/live.py; a recording,
launch/viewing/recorded.py).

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

Scans are coloured by drone, or by a saliency computed in the viewer (launch/viewing/saliency.py).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from comms import keys
from comms.messages import AgentStatus, PlanStatus
from launch.viewing.geometry import DEFAULT_RADIUS_M
from launch.viewing.rerun_stream import require_rerun
from launch.viewing.saliency import Saliency
from launch.viewing.scene import (
    PathTrails,
    comm_edges,
    drone_color,
    drone_labels,
    event_text,
    obstacle_batches,
    saliency_colors,
    sample_trajectory,
    scan_points_world,
)

# The kinds the view draws; layers and clock are not drawn (the graph is geometric, the time is in
# every message).
VIEW_KINDS = frozenset({"poses", "obstacles", "event", "result", "scan", "traj"})
# Sizes in screen points, not metres: at a scene scale of 20 m, a 15 cm drone or a 3 cm dot vanishes.
# Distances at the drone's true size d are launch/plot.py's job.
DRONE_UI_RADIUS = 5.0
SCAN_POINT_UI_RADIUS = 1.5
COMMS_UI_RADIUS = 1.0
STATIC_OBSTACLE_RGBA = (150, 150, 150, 255)
MOVING_OBSTACLE_RGBA = (230, 150, 60, 255)
COMMS_RGBA = (90, 200, 255, 200)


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
