"""A recorded run as an MCAP file Foxglove draws: `python launch/replay.py RUN --foxglove OUT.mcap`.

Needs the optional extra: `pip install -e .[foxglove]` (foxglove-sdk; nothing else in the project
imports it). A run's own `run.mcap` holds the msgpack bytes as they travelled (comms/recording.py), which
Foxglove cannot decode; `convert(recording, out)` reads it with the project's reader and writes the same
run with Foxglove's schemas (protobuf, written by the SDK), every timestamp on the run's **sim clock**
(the `t` of the messages, nanoseconds from t = 0), so the app's timeline scrubs the mission, not the
wall time the recorder received it at. docs/FOXGLOVE.md says how to open it and what each channel is.

Channels (frames: `world`, z up, metres; `drone_<id>` at the drone's position, axes parallel to the
world's, because a scan's points are world-aligned offsets from the drone; `drone_<id>_body` its attitude):

- `/tf` (foxglove.FrameTransforms): world -> drone_<id> for every drone of each `poses` message;
- `/attitude` (foxglove.FrameTransform): drone_<id> -> drone_<id>_body from each scan's quaternion;
- `/drone_<id>/scan` (foxglove.PointCloud, frame drone_<id>): each scan's returns, one per message; an
  empty cloud once the drone stops flying (reached, collided, killed, ...), so its last scan goes too;
- `/drone_<id>/plan` (foxglove.SceneUpdate): each committed trajectory, its B-spline sampled with
  comms/trajectory.py, living for its duration; deleted when the drone stops flying;
- `/paths` and `/paths/history` (foxglove.SceneUpdate): each drone's flown path up to now: its last
  `PATH_PIECE_TICKS` poses every poses tick, the rest whenever a piece is full (all drones in each
  message: Foxglove restores only a topic's last message when it seeks);
- `/drones` (foxglove.SceneUpdate): a sphere of the drone radius d on each drone frame with its id
  and status, whenever a status changes; `/goals`: each drone's goal from its scans;
- `/obstacles/static` (once) and `/obstacles/moving` (every obstacles message) (foxglove.SceneUpdate):
  spheres, boxes and cylinders, with the ids the result file uses (`obstacle:12`);
- `/events` (foxglove.Log): the world's events, the launcher's kill and stop notices, presence changes
  and the result;
- `/metrics` (JSON, schema pcswarm.Metrics): per poses tick the speeds, the closest pair of drones and
  the nearest obstacle surface (centre distances, as launch/plot.py draws them), for the Plot panel;
- MCAP metadata `run` (the recording's), `result` (RUN/result.json's headline figures, the file itself
  as an attachment) and `conversion` (what was read and written).

Layers and unknown keys are not shown (counted as skipped); a message that does not decode is counted
as undecodable (the first error per kind kept), never dropped silently: `ConversionReport` accounts for
every recorded message. The clock sets the time of the messages that carry none (presence tokens).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from comms import codec, keys
from comms.messages import AgentStatus, EventKind, MotionColumn, MotionKind, ObstacleShape, PlanStatus
from comms.recording import (
    PRESENCE_KIND,
    RecordingError,
    check_recording,
    find_recording,
    iter_messages,
    key_class,
)

INSTALL_HINT = "pip install -e .[foxglove]"
RESULT_NAME = "result.json"

WORLD_FRAME = "world"
TF_TOPIC = "/tf"
ATTITUDE_TOPIC = "/attitude"
PATHS_TOPIC = "/paths"
PATH_HISTORY_TOPIC = "/paths/history"
DRONES_TOPIC = "/drones"
GOALS_TOPIC = "/goals"
STATIC_OBSTACLES_TOPIC = "/obstacles/static"
MOVING_OBSTACLES_TOPIC = "/obstacles/moving"
EVENTS_TOPIC = "/events"
METRICS_TOPIC = "/metrics"

DEFAULT_RADIUS_M = 0.15  # the kinematic drone's d, when the recording does not say
TRAJ_SAMPLES = 24  # points per drawn trajectory: 7 cubic pieces, smooth enough on screen
PATH_THICKNESS_M = 0.03
PATH_PIECE_TICKS = 45  # 3 s at 15 Hz: the recent piece of a flown path, re-sent every tick
PLAN_THICKNESS_M = 0.05
# tab10, as launch/plot.py and launch/viz.py colour drones, so the pictures agree.
PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
STATIC_OBSTACLE_RGBA = (0.59, 0.59, 0.59, 0.85)
MOVING_OBSTACLE_RGBA = (0.90, 0.59, 0.24, 0.85)
# Kinds turned into Foxglove messages (clock: the time base only); the rest is counted as skipped.
CONVERTED = frozenset(
    {"scan", "traj", "poses", "obstacles", "event", "kill", "stop", "result", "presence", "clock"}
)
SKIPPED_WHY = {
    "layer": "GNN layer features: numbers between agents, nothing to place in 3D",
    "unknown": "a swarm/** key outside the wire contract",
}
METRICS_SCHEMA: dict[str, Any] = {
    "title": "pcswarm.Metrics",
    "description": "Per world tick: speeds and centre distances (m) of the drones, from the poses message",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "t": {"type": "number", "description": "sim time, s"},
        "flying": {"type": "integer"},
        "speed_mean_mps": {"type": "number", "description": "over flying drones"},
        "speed_max_mps": {"type": "number"},
        "min_separation_m": {
            "type": "number",
            "description": "closest pair of drone centres (collided drones left out); contact below 2d",
        },
        "min_obstacle_distance_m": {
            "type": "number",
            "description": "nearest drone centre to obstacle surface; contact below d",
        },
        "radius_m": {"type": "number", "description": "the drone radius d"},
        "drones": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "id": {"type": "integer"},
                    "label": {"type": "string"},
                    "status": {"type": "string"},
                    "speed_mps": {"type": "number"},
                    "separation_m": {"type": "number"},
                    "obstacle_distance_m": {"type": "number"},
                },
            },
        },
    },
}


class FoxgloveUnavailable(RuntimeError):
    """foxglove-sdk is not installed (the optional extra); the message says how to install it."""


def require_foxglove() -> Any:
    """The foxglove module, or FoxgloveUnavailable naming the extra to install."""
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
    except ImportError as err:
        raise FoxgloveUnavailable(
            "Foxglove output (an MCAP file, the live server) needs foxglove-sdk, the project's optional"
            f" 'foxglove' extra: {INSTALL_HINT} ({err})"
        ) from None
    return foxglove


def scan_topic(agent: int) -> str:
    return f"/drone_{int(agent)}/scan"


def plan_topic(agent: int) -> str:
    return f"/drone_{int(agent)}/plan"


def drone_frame(agent: int) -> str:
    return f"drone_{int(agent)}"


def body_frame(agent: int) -> str:
    return f"drone_{int(agent)}_body"


@dataclass
class ChannelCount:
    topic: str
    schema: str  # e.g. foxglove.PointCloud
    messages: int = 0


@dataclass
class ConversionReport:
    """What a conversion read and wrote. Counts of recorded messages are by key class
    (comms/recording.py `key_class`: scan, traj, poses, ..., `kill` for the launcher's kill notices)."""

    recording: Path
    out: Path
    channels: dict[str, ChannelCount] = field(default_factory=dict)  # by topic
    input_counts: dict[str, int] = field(default_factory=dict)  # every recorded message
    converted: dict[str, int] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)  # kinds not shown (SKIPPED_WHY)
    errors: dict[str, str] = field(default_factory=dict)  # the first decoding error per class
    scan_clears: int = 0  # empty clouds sent when a drone stopped flying
    plan_clears: int = 0  # plan deletions sent when a drone stopped flying
    drones: list[int] = field(default_factory=list)
    sim_span_s: tuple[float, float] = (0.0, 0.0)
    complete: bool = True  # False: the recording ended before its footer (read with allow_truncated)
    wall_s: float = 0.0
    out_bytes: int = 0

    def messages_written(self) -> int:
        return sum(c.messages for c in self.channels.values())

    def unaccounted(self) -> dict[str, int]:
        """Recorded messages neither converted, nor skipped, nor counted undecodable ({}: none)."""
        out = {}
        for kind, n in self.input_counts.items():
            rest = n - self.converted.get(kind, 0) - self.undecodable.get(kind, 0) - self.skipped.get(kind, 0)
            if rest:
                out[kind] = rest
        return out

    def channel_groups(self) -> list[tuple[str, str, int, int]]:
        """(topic or pattern, schema, channels, messages): the per-drone topics folded into one row."""
        groups: dict[tuple[str, str], list[int]] = {}
        for c in self.channels.values():
            pattern = c.topic
            parts = c.topic.split("/")
            if len(parts) == 3 and parts[1].startswith("drone_"):
                pattern = f"/drone_<id>/{parts[2]}"
            groups.setdefault((pattern, c.schema), []).append(c.messages)
        return [(p, s, len(v), sum(v)) for (p, s), v in sorted(groups.items())]

    def summary(self) -> str:
        """One paragraph: where, what, how many, how long."""
        channels = ", ".join(
            f"{p} ({s}{f', {k} channels' if k > 1 else ''}) {n}" for p, s, k, n in self.channel_groups()
        )
        read = ", ".join(f"{k} {n}" for k, n in sorted(self.converted.items()))
        skipped = ", ".join(f"{k} {n}" for k, n in sorted(self.skipped.items())) or "none"
        bad = ", ".join(f"{k} {n}" for k, n in sorted(self.undecodable.items())) or "none"
        return (
            f"wrote {self.out} ({self.out_bytes / 1e6:.1f} MB) from {self.recording}"
            f"{'' if self.complete else ' (truncated recording)'} in {self.wall_s:.1f} s:"
            f" {len(self.channels)} channels, {self.messages_written()} messages [{channels}]"
            f" ({self.scan_clears} scan clears, {self.plan_clears} plan deletions when drones stopped);"
            f" {sum(self.input_counts.values())} recorded messages of {len(self.drones)} drones, converted"
            f" [{read}], not shown [{skipped}], undecodable [{bad}]; sim time"
            f" {self.sim_span_s[0]:.2f} to {self.sim_span_s[1]:.2f} s."
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "recording": str(self.recording),
            "out": str(self.out),
            "channels": {t: {"schema": c.schema, "messages": c.messages} for t, c in self.channels.items()},
            "input_counts": self.input_counts,
            "converted": self.converted,
            "skipped": self.skipped,
            "undecodable": self.undecodable,
            "errors": self.errors,
            "scan_clears": self.scan_clears,
            "plan_clears": self.plan_clears,
            "drones": self.drones,
            "sim_span_s": list(self.sim_span_s),
            "complete": self.complete,
            "wall_s": self.wall_s,
            "out_bytes": self.out_bytes,
        }


# --- geometry helpers (numpy only) -------------------------------------------------------------------


def ns_of(t: float) -> int:
    """Sim seconds -> the integer nanoseconds of MCAP log times (never negative)."""
    return max(0, int(round(float(t) * 1e9)))


def sample_trajectory(msg: Mapping[str, Any], samples: int = TRAJ_SAMPLES) -> np.ndarray:
    """(samples, 3) world positions along a traj message's clamped cubic B-spline, t0 to t0 + duration."""
    from comms.trajectory import BSpline  # numpy + scipy: the evaluation the world itself uses

    cp = np.asarray(msg["control_points"], dtype=np.float64)
    duration = float(msg["duration"])
    spline = BSpline(horizon=duration, n_control=cp.shape[0])
    return spline.evaluate(cp, np.linspace(0.0, duration, samples))


def z_to_axis(axis: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w): the quaternion turning +z onto a unit axis (Foxglove's cylinders lie along z)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(a)
    a = a / norm if norm > 1e-12 else np.array([0.0, 0.0, 1.0])
    w = 1.0 + a[2]
    if w < 1e-9:  # the axis is -z: a half turn about x
        return (1.0, 0.0, 0.0, 0.0)
    q = np.array([-a[1], a[0], 0.0, w])  # z x a, and 1 + z.a
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def obstacle_primitives(msg: Mapping[str, Any]) -> list[tuple[int, str, bool, np.ndarray, np.ndarray, tuple]]:
    """(index, shape, moving, centre (3,), full size (3,), orientation xyzw) per obstacle of an obstacles
    message, the sizes read per comms/messages.py: sphere [r, 0, 0], box half sizes, cylinder
    [r, half_length, 0] along its axis."""
    shapes = np.asarray(msg["shapes"], dtype=np.int64).reshape(-1)
    centers = np.asarray(msg["centers"], dtype=np.float64).reshape(-1, 3)
    sizes = np.asarray(msg["sizes"], dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(msg["axes"], dtype=np.float64).reshape(-1, 3)
    motion = np.asarray(msg["motion"], dtype=np.float64).reshape(len(shapes), -1)
    out = []
    identity = (0.0, 0.0, 0.0, 1.0)
    for k, code in enumerate(shapes):
        moving = bool(motion[k, MotionColumn.CODE] != MotionKind.STATIC)
        s = sizes[k]
        if code == ObstacleShape.SPHERE:
            out.append((k, "sphere", moving, centers[k], np.full(3, 2 * s[0]), identity))
        elif code == ObstacleShape.BOX:
            out.append((k, "box", moving, centers[k], 2 * s, identity))
        else:
            size = np.array([2 * s[0], 2 * s[0], 2 * s[1]])
            out.append((k, "cylinder", moving, centers[k], size, z_to_axis(axes[k])))
    return out


def obstacle_geometry(msg: Mapping[str, Any]) -> Any:
    """The world's distance functions (world/collisions.py) for an obstacles message's shapes."""
    from world.collisions import ObstacleGeometry

    return ObstacleGeometry.from_message(msg["shapes"], msg["sizes"], msg["axes"])


def pose_metrics(
    msg: Mapping[str, Any], radius: float, geometry: Any = None, centers: np.ndarray | None = None
) -> dict[str, Any]:
    """The /metrics message of a poses message. A figure with nothing to measure (no obstacles, a lone
    drone, nobody flying) is left out rather than null: one JSON type per field, as the app's schema
    reader expects."""
    ids = [int(i) for i in np.asarray(msg["ids"]).reshape(-1)]
    p = np.asarray(msg["positions"], dtype=np.float64).reshape(-1, 3)
    v = np.asarray(msg["velocities"], dtype=np.float64).reshape(-1, 3)
    statuses = [str(s) for s in msg["statuses"]]
    flying = np.array([s == AgentStatus.FLYING for s in statuses], dtype=bool)
    present = np.array([s != AgentStatus.COLLIDED for s in statuses], dtype=bool)  # as launch/plot.py
    speed = np.linalg.norm(v, axis=1)
    sep = np.full(len(ids), np.nan)
    if len(ids) > 1:
        pair = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        pair[~(present[:, None] & present[None, :])] = np.inf
        np.fill_diagonal(pair, np.inf)
        sep = pair.min(axis=1)
        sep[~np.isfinite(sep)] = np.nan
    d_obs = np.full(len(ids), np.nan)
    if geometry is not None and geometry.n and centers is not None and len(ids):
        d_obs = geometry.distances(p, centers).min(axis=1)
    d_obs[~present] = np.nan

    def num(x: float) -> float | None:
        return None if not math.isfinite(x) else round(float(x), 6)

    def lowest(x: np.ndarray) -> float | None:
        x = x[np.isfinite(x)]
        return num(float(x.min())) if x.size else None

    def present(d: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in d.items() if v is not None}

    return present(
        {
            "tick": int(msg["tick"]),
            "t": float(msg["t"]),
            "flying": int(flying.sum()),
            "speed_mean_mps": num(float(speed[flying].mean())) if flying.any() else None,
            "speed_max_mps": num(float(speed[flying].max())) if flying.any() else None,
            "min_separation_m": lowest(sep),
            "min_obstacle_distance_m": lowest(d_obs),
            "radius_m": float(radius),
            "drones": [
                present(
                    {
                        "id": i,
                        "label": f"drone {i}",
                        "status": s,
                        "speed_mps": round(float(speed[k]), 6),
                        "separation_m": num(sep[k]),
                        "obstacle_distance_m": num(d_obs[k]),
                    }
                )
                for k, (i, s) in enumerate(zip(ids, statuses, strict=True))
            ],
        }
    )


EVENT_LEVELS = {
    EventKind.COLLISION: "Error",
    EventKind.BREACH: "Warning",
    EventKind.KILLED: "Warning",
    EventKind.LOST: "Warning",
    EventKind.TIMEOUT: "Warning",
    EventKind.HUNG: "Warning",
    EventKind.REACHED: "Info",
    EventKind.RESUMED: "Info",
}


def event_line(key: str, msg: Mapping[str, Any]) -> tuple[str, str, str]:
    """(name, level, text) of an event message for the Log panel."""
    who = "launcher" if key == keys.LAUNCH_KILLS else "world"
    partner = f" with {msg['partner']}" if msg.get("partner") else ""
    detail = f": {msg['detail']}" if msg.get("detail") else ""
    text = f"t={float(msg['t']):.2f}s drone {msg['agent']} {msg['kind']}{partner}{detail}"
    return who, EVENT_LEVELS.get(str(msg["kind"]), "Info"), text


def result_summary(result: Mapping[str, Any]) -> dict[str, str]:
    """The headline figures of a result file as MCAP metadata (strings; non-strings as JSON)."""
    out: dict[str, str] = {}
    for k, v in result.items():
        if isinstance(v, str):
            out[k] = v
        elif v is None or isinstance(v, bool | int | float):
            out[k] = json.dumps(v)
    agents = result.get("agents")
    if isinstance(agents, list):
        reached = sum(bool(a.get("reached")) for a in agents if isinstance(a, dict))
        out["reached"] = f"{reached}/{len(agents)}"
    if isinstance(result.get("status_counts"), dict):
        out["status_counts"] = json.dumps(result["status_counts"], sort_keys=True)
    return out


# --- the converter ---------------------------------------------------------------------------------------


class Channels:
    """The Foxglove side of a conversion: channels of one SDK context, made on first use and counted in
    `counts.channels` (a ConversionReport, or the live server's stats). The converter logs through
    `log` and `event`, and asks `wants` before it builds a message that only a reader would use."""

    def __init__(self, fg: Any, ctx: Any, counts: Any) -> None:
        self.fg = fg
        self.ctx = ctx
        self.counts = counts
        self._channels: dict[str, Any] = {}

    def channel(self, topic: str, channel_type: str) -> Any:
        """The channel of `topic`, made now if new: `channel_type` names the SDK's typed channel
        (`PointCloud` for foxglove.channels.PointCloudChannel) or is `json` for /metrics."""
        ch = self._channels.get(topic)
        if ch is None:
            if channel_type == "json":
                ch = self.fg.Channel(topic, schema=METRICS_SCHEMA, context=self.ctx)
            else:
                ch = getattr(self.fg.channels, f"{channel_type}Channel")(topic, context=self.ctx)
            self._channels[topic] = ch
            self.counts.channels[topic] = ChannelCount(topic, ch.schema_name() or "")
        return ch

    def log(self, topic: str, channel_type: str, message: Any, t_ns: int) -> None:
        """One message on `topic` (see `channel`), at log time `t_ns`."""
        self.channel(topic, channel_type).log(message, log_time=t_ns)
        self.counts.channels[topic].messages += 1

    def wants(self, topic: str, channel_type: str) -> bool:
        """Whether a message on `topic` would reach anyone (a file takes everything)."""
        return True

    def event(self, t_ns: int, message: Any) -> None:
        """A Log message for EVENTS_TOPIC."""
        self.log(EVENTS_TOPIC, "Log", message, t_ns)


class _Writer(Channels):
    """The MCAP file: Log messages held and written in time order at the end (they come from several
    sources whose times interleave)."""

    def __init__(self, fg: Any, path: Path, report: ConversionReport) -> None:
        ctx = fg.Context()  # our own: channels of an earlier conversion stay out of this file
        super().__init__(fg, ctx, report)
        self.mcap = fg.open_mcap(str(path), allow_overwrite=True, context=ctx)
        self._logs: list[tuple[int, int, Any]] = []

    def event(self, t_ns: int, message: Any) -> None:
        self._logs.append((t_ns, len(self._logs), message))

    def finish(self, metadata: dict[str, dict[str, str]], attachments: Iterable[tuple[str, bytes]]) -> None:
        for t_ns, _, msg in sorted(self._logs, key=lambda e: (e[0], e[1])):
            self.log(EVENTS_TOPIC, "Log", msg, t_ns)
        for name, data in metadata.items():
            if data:
                self.mcap.write_metadata(name, data)
        for name, data in attachments:
            self.mcap.attach(log_time=0, create_time=0, name=name, media_type="application/json", data=data)
        self.mcap.close()

    def abort(self) -> None:
        self.mcap.close()


class Converter:
    """Decoded swarm messages -> Foxglove messages, through `Channels` (the file's `_Writer`, the live
    server's channels in launch/viewing/foxglove_live.py): the per-kind conversion, which keeps only
    what it needs between messages (statuses, paths, goals, obstacles). `handle(key, cls, msg)` takes
    one message of a class in CONVERTED (comms/recording.py `key_class`)."""

    def __init__(self, fg: Any, writer: Channels, report: Any, radius: float, piece_ticks: int) -> None:
        self.piece_ticks = piece_ticks
        self.fg, self.m = fg, fg.messages
        self.w = writer
        self.report = report
        self.radius = radius
        self.now_ns = 0  # the latest sim time seen: the time of messages that carry none
        self.first_ns: int | None = None
        self.statuses: dict[int, str] = {}
        self.paths: dict[int, list[Any]] = {}  # every pose of a drone's flight so far
        self.piece_start: dict[int, int] = {}  # where its recent piece begins in paths[i]
        self.goals: dict[int, np.ndarray] = {}
        self.has_scan: set[int] = set()
        self.has_plan: set[int] = set()
        self.geometry: Any = None
        self.centers: np.ndarray | None = None
        self.static_drawn = False
        self.drones: set[int] = set()
        self.pending_metrics: Mapping[str, Any] | None = None

    # -- message helpers --
    def stamp(self, t_ns: int) -> Any:
        return self.m.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)

    def color(self, hex_rgb: str, alpha: float = 1.0) -> Any:
        r, g, b = (int(hex_rgb[i : i + 2], 16) / 255 for i in (1, 3, 5))
        return self.m.Color(r=r, g=g, b=b, a=alpha)

    def drone_color(self, agent: int, alpha: float = 1.0) -> Any:
        return self.color(PALETTE[agent % len(PALETTE)], alpha)

    def pose(self, p: Iterable[float] = (0.0, 0.0, 0.0), q: Iterable[float] = (0.0, 0.0, 0.0, 1.0)) -> Any:
        x, y, z = (float(c) for c in p)
        qx, qy, qz, qw = (float(c) for c in q)
        return self.m.Pose(
            position=self.m.Vector3(x=x, y=y, z=z), orientation=self.m.Quaternion(x=qx, y=qy, z=qz, w=qw)
        )

    def at(self, t: float) -> int:
        t_ns = ns_of(t)
        self.now_ns = max(self.now_ns, t_ns)
        self.first_ns = t_ns if self.first_ns is None else min(self.first_ns, t_ns)
        return t_ns

    # -- per kind --
    def handle(self, key: str, cls: str, msg: Mapping[str, Any]) -> None:
        if cls == "poses":
            self.poses(msg)
        elif cls == "scan":
            self.scan(keys.parse_agent_id(key), msg)
        elif cls == "traj":
            self.traj(keys.parse_agent_id(key), msg)
        elif cls == "obstacles":
            self.obstacles(msg)
        elif cls in ("event", "kill"):
            name, level, text = event_line(key, msg)
            self.log_line(self.at(msg["t"]), name, level, text)
        elif cls == "stop":
            detail = f": {msg['detail']}" if msg.get("detail") else ""
            text = f"t={float(msg['t']):.2f}s drone {msg['agent']} stopped for {float(msg['duration_s']):g}"
            self.log_line(self.at(msg["t"]), "launcher", "Warning", f"{text} wall s{detail}")
        elif cls == "presence":
            who = f"drone {keys.parse_agent_id(key)}" if keys.is_agent_key(key) else key.split("/")[1]
            state = "appeared" if msg.get("alive") else "vanished"
            self.log_line(self.now_ns, "presence", "Debug", f"{who}: liveliness token {state}")
        elif cls == "result":
            self.result(msg)
        elif cls == "clock":
            self.at(msg["t"])

    def log_line(self, t_ns: int, name: str, level: str, text: str) -> None:
        self.w.event(
            t_ns,
            self.m.Log(
                timestamp=self.stamp(t_ns), level=getattr(self.m.LogLevel, level), message=text, name=name
            ),
        )

    def poses(self, msg: Mapping[str, Any]) -> None:
        m = self.m
        t_ns = self.at(msg["t"])
        ts = self.stamp(t_ns)
        ids = [int(i) for i in np.asarray(msg["ids"]).reshape(-1)]
        positions = np.asarray(msg["positions"], dtype=np.float64).reshape(-1, 3)
        statuses = [str(s) for s in msg["statuses"]]
        self.drones.update(ids)
        if self.w.wants(TF_TOPIC, "FrameTransforms"):
            identity = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            transforms = [
                m.FrameTransform(
                    timestamp=ts,
                    parent_frame_id=WORLD_FRAME,
                    child_frame_id=drone_frame(i),
                    translation=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    rotation=identity,
                )
                for i, p in zip(ids, positions, strict=True)
            ]
            self.w.log(TF_TOPIC, "FrameTransforms", m.FrameTransforms(transforms=transforms), t_ns)

        changed = False
        for i, p, s in zip(ids, positions, statuses, strict=True):
            was = self.statuses.get(i)
            if was != s:
                changed = True
            if was in (None, AgentStatus.FLYING) or s == AgentStatus.FLYING:
                # The path grows while the drone flies, and takes its last point when it stops.
                self.paths.setdefault(i, []).append(m.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])))
            if was == AgentStatus.FLYING and s != AgentStatus.FLYING:
                self.stopped(i, t_ns)
            self.statuses[i] = s
        # Each message holds every drone's current piece (Foxglove restores only a topic's last message
        # on a seek); a piece that is full becomes history, which has its own topic and is re-sent only
        # then: the file grows with the run's length, not with its square.
        grown = False
        for i, pts in self.paths.items():
            if len(pts) - self.piece_start.get(i, 0) > self.piece_ticks:
                self.piece_start[i] = len(pts) - 2  # the recent piece keeps its last segment
                grown = True
        if grown:
            history = [
                self.path_entity(i, pts[: self.piece_start[i] + 1], "history", ts)
                for i, pts in sorted(self.paths.items())
                if self.piece_start.get(i, 0) > 0
            ]
            self.w.log(PATH_HISTORY_TOPIC, "SceneUpdate", m.SceneUpdate(entities=history), t_ns)
        if self.w.wants(PATHS_TOPIC, "SceneUpdate"):
            pieces = [
                self.path_entity(i, pts[self.piece_start.get(i, 0) :], "recent", ts)
                for i, pts in sorted(self.paths.items())
                if len(pts) - self.piece_start.get(i, 0) > 1
            ]
            if pieces:
                self.w.log(PATHS_TOPIC, "SceneUpdate", m.SceneUpdate(entities=pieces), t_ns)
        if changed:
            self.w.log(DRONES_TOPIC, "SceneUpdate", self.bodies(ts), t_ns)
        self.flush_metrics()
        self.pending_metrics = msg

    def path_entity(self, agent: int, points: list[Any], part: str, ts: Any) -> Any:
        m = self.m
        line = m.LinePrimitive(
            type=m.LinePrimitiveLineType.LineStrip,
            pose=self.pose(),
            thickness=PATH_THICKNESS_M,
            points=points,
            color=self.drone_color(agent, 0.8),
        )
        return m.SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=f"path_{agent}_{part}", lines=[line])

    def flush_metrics(self) -> None:
        """The /metrics message of the poses held back: the world sends a tick's obstacles after its
        poses, so a poses message waits for them (or the next poses) to measure against the same tick."""
        msg, self.pending_metrics = self.pending_metrics, None
        if msg is not None and self.w.wants(METRICS_TOPIC, "json"):
            metrics = pose_metrics(msg, self.radius, self.geometry, self.centers)
            self.w.log(METRICS_TOPIC, "json", metrics, ns_of(msg["t"]))

    def bodies(self, ts: Any) -> Any:
        m = self.m
        entities = []
        for i, s in sorted(self.statuses.items()):
            flying = s == AgentStatus.FLYING
            d = 2 * self.radius
            entities.append(
                m.SceneEntity(
                    timestamp=ts,
                    frame_id=drone_frame(i),
                    id=f"drone_{i}",
                    frame_locked=True,  # the sphere rides on the drone's frame as /tf moves it
                    metadata=[m.KeyValuePair(key="status", value=s)],
                    spheres=[
                        m.SpherePrimitive(
                            pose=self.pose(),
                            size=m.Vector3(x=d, y=d, z=d),
                            color=self.drone_color(i, 1.0 if flying else 0.35),
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=self.pose((0.0, 0.0, 2.5 * self.radius)),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=self.color("#ffffff"),
                            text=str(i) if flying else f"{i} {s}",
                        )
                    ],
                )
            )
        return m.SceneUpdate(entities=entities)

    def stopped(self, agent: int, t_ns: int) -> None:
        """A drone left flying: its last scan and plan are history, so clear them."""
        m = self.m
        if agent in self.has_scan:
            self.w.log(scan_topic(agent), "PointCloud", self.cloud(agent, np.zeros((0, 3)), t_ns), t_ns)
            self.report.scan_clears += 1
        if agent in self.has_plan:
            deletion = m.SceneEntityDeletion(
                timestamp=self.stamp(t_ns), type=m.SceneEntityDeletionType.MatchingId, id=f"plan_{agent}"
            )
            self.w.log(plan_topic(agent), "SceneUpdate", m.SceneUpdate(deletions=[deletion]), t_ns)
            self.report.plan_clears += 1

    def cloud(self, agent: int, points: np.ndarray, t_ns: int) -> Any:
        m = self.m
        xyz = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
        fields = [
            m.PackedElementField(name=n, offset=4 * k, type=m.PackedElementFieldNumericType.Float32)
            for k, n in enumerate("xyz")
        ]
        return m.PointCloud(
            timestamp=self.stamp(t_ns),
            frame_id=drone_frame(agent),
            pose=self.pose(),
            point_stride=12,
            fields=fields,
            data=xyz.tobytes(),
        )

    def scan(self, agent: int, msg: Mapping[str, Any]) -> None:
        m = self.m
        t_ns = self.at(msg["t"])
        self.drones.add(agent)
        # The message's points are world-aligned offsets from the drone: exactly the drone_<id> frame.
        if self.w.wants(scan_topic(agent), "PointCloud"):
            self.w.log(scan_topic(agent), "PointCloud", self.cloud(agent, msg["points"], t_ns), t_ns)
        self.has_scan.add(agent)
        if self.w.wants(ATTITUDE_TOPIC, "FrameTransform"):
            qw, qx, qy, qz = (float(c) for c in np.asarray(msg["quaternion"]).reshape(4))
            attitude = m.FrameTransform(
                timestamp=self.stamp(t_ns),
                parent_frame_id=drone_frame(agent),
                child_frame_id=body_frame(agent),
                translation=m.Vector3(x=0.0, y=0.0, z=0.0),
                rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
            )
            self.w.log(ATTITUDE_TOPIC, "FrameTransform", attitude, t_ns)
        goal = np.asarray(msg["goal"], dtype=np.float64).reshape(3)
        old = self.goals.get(agent)
        if old is None or np.abs(old - goal).max() > 1e-3:
            self.goals[agent] = goal
            self.w.log(GOALS_TOPIC, "SceneUpdate", self.goal_update(t_ns), t_ns)

    def goal_update(self, t_ns: int) -> Any:
        m = self.m
        d = 4 * self.radius
        return m.SceneUpdate(
            entities=[
                m.SceneEntity(
                    timestamp=self.stamp(t_ns),
                    frame_id=WORLD_FRAME,
                    id=f"goal_{i}",
                    metadata=[m.KeyValuePair(key="goal of", value=f"drone {i}")],
                    spheres=[
                        m.SpherePrimitive(
                            pose=self.pose(g), size=m.Vector3(x=d, y=d, z=d), color=self.drone_color(i, 0.35)
                        )
                    ],
                )
                for i, g in sorted(self.goals.items())
            ]
        )

    def traj(self, agent: int, msg: Mapping[str, Any]) -> None:
        m = self.m
        t_ns = self.at(msg["t0"])
        self.drones.add(agent)
        self.has_plan.add(agent)
        if not self.w.wants(plan_topic(agent), "SceneUpdate"):
            return
        samples = sample_trajectory(msg)
        pts = [m.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in samples]
        status = str(msg["status"])
        texts = []
        if status != PlanStatus.OK:
            texts.append(
                m.TextPrimitive(
                    pose=self.pose(samples[-1]),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=self.drone_color(agent),
                    text=status,
                )
            )
        entity = m.SceneEntity(
            timestamp=self.stamp(t_ns),
            frame_id=WORLD_FRAME,
            id=f"plan_{agent}",
            lifetime=self.fg.messages.Duration.from_secs(float(msg["duration"])),
            metadata=[
                m.KeyValuePair(key="status", value=status),
                m.KeyValuePair(key="tick", value=str(int(msg["tick"]))),
                m.KeyValuePair(key="plan_ms", value=f"{float(msg['plan_ms']):.3f}"),
            ],
            lines=[
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineStrip,
                    pose=self.pose(),
                    thickness=PLAN_THICKNESS_M,
                    points=pts,
                    color=self.drone_color(agent),
                )
            ],
            texts=texts,
        )
        self.w.log(plan_topic(agent), "SceneUpdate", m.SceneUpdate(entities=[entity]), t_ns)

    def obstacles(self, msg: Mapping[str, Any]) -> None:
        m = self.m
        t_ns = self.at(msg["t"])
        ts = self.stamp(t_ns)
        if self.geometry is None or self.geometry.n != len(np.asarray(msg["shapes"]).reshape(-1)):
            self.geometry = obstacle_geometry(msg)
        self.centers = np.asarray(msg["centers"], dtype=np.float64).reshape(-1, 3)
        if self.pending_metrics is not None and int(self.pending_metrics["tick"]) == int(msg["tick"]):
            self.flush_metrics()
        static, moving = [], []
        show_moving = self.w.wants(MOVING_OBSTACLES_TOPIC, "SceneUpdate")
        for k, shape, is_moving, c, size, q in obstacle_primitives(msg):
            if not is_moving and self.static_drawn:
                continue  # static obstacles do not move: drawn once, for the whole run
            if is_moving and not show_moving:
                continue
            r, g, b, a = MOVING_OBSTACLE_RGBA if is_moving else STATIC_OBSTACLE_RGBA
            color = m.Color(r=r, g=g, b=b, a=a)
            prim = {
                "pose": self.pose(c, q),
                "size": m.Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                "color": color,
            }
            parts: dict[str, Any] = {
                "sphere": {"spheres": [m.SpherePrimitive(**prim)]},
                "box": {"cubes": [m.CubePrimitive(**prim)]},
                "cylinder": {"cylinders": [m.CylinderPrimitive(bottom_scale=1.0, top_scale=1.0, **prim)]},
            }[shape]
            entity = m.SceneEntity(
                timestamp=ts,
                frame_id=WORLD_FRAME,
                id=f"obstacle:{k}",  # the result file's name for it (collisions' partner)
                metadata=[m.KeyValuePair(key="shape", value=shape)],
                **parts,
            )
            (moving if is_moving else static).append(entity)
        if not self.static_drawn:
            self.static_drawn = True
            if static:
                self.w.log(STATIC_OBSTACLES_TOPIC, "SceneUpdate", m.SceneUpdate(entities=static), t_ns)
        if moving:
            self.w.log(MOVING_OBSTACLES_TOPIC, "SceneUpdate", m.SceneUpdate(entities=moving), t_ns)

    def result(self, msg: Mapping[str, Any]) -> None:
        result = json.loads(msg["json"])  # the codec checked it parses as a JSON object
        t = result.get("t_end")
        t_ns = self.at(t) if isinstance(t, int | float) else self.now_ns
        agents = [a for a in result.get("agents") or [] if isinstance(a, dict)]
        reached = sum(bool(a.get("reached")) for a in agents)
        ok = bool(result.get("success"))
        text = (
            f"t={t_ns / 1e9:.2f}s result: {'success' if ok else 'failure'},"
            f" {reached}/{len(agents)} drones reached their goals"
        )
        self.log_line(t_ns, "world", "Info" if ok else "Warning", text)


def convert(
    recording: str | Path,
    out: str | Path,
    allow_truncated: bool = False,
    path_piece_ticks: int = PATH_PIECE_TICKS,
) -> ConversionReport:
    """Write the run of `recording` (RUN/run.mcap, or the folder RUN) into `out` with Foxglove's schemas.

    FoxgloveUnavailable without the extra; RecordingError (naming the file and the problem) for a
    missing, non-MCAP, corrupt, truncated (unless `allow_truncated`) or empty recording; ValueError if
    `out` is the recording itself. `out` appears only when the conversion succeeded (written beside it
    first, then renamed), and is replaced if it exists.
    """
    start = time.monotonic()
    if path_piece_ticks < 2:
        raise ValueError(f"path_piece_ticks must be >= 2, got {path_piece_ticks}")
    fg = require_foxglove()
    path = find_recording(recording)
    out = Path(out)
    if out.exists() and out.resolve() == path.resolve():
        raise ValueError(f"{out}: the output would overwrite the recording itself")
    complete = check_recording(path, allow_truncated)
    report = ConversionReport(recording=path, out=out, complete=complete)
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(out.name + ".part")
    metadata: dict[str, dict[str, str]] = {}
    writer = _Writer(fg, part, report)
    ok = False
    try:
        inputs: Counter[str] = Counter()
        converted: Counter[str] = Counter()
        bad: Counter[str] = Counter()
        skipped: Counter[str] = Counter()
        conv: Converter | None = None
        result_msg: dict[str, Any] | None = None
        for m in iter_messages(path, None, allow_truncated, metadata):
            if conv is None:  # the launcher's run metadata opens the file: the radius is known now
                conv = Converter(fg, writer, report, radius_of(metadata), path_piece_ticks)
            cls = key_class(m.key, m.kind)
            inputs[cls] += 1
            if cls not in CONVERTED:
                skipped[cls] += 1
                continue
            try:
                msg = m.decode()
                if cls == PRESENCE_KIND and not isinstance(msg, dict):
                    raise ValueError(f"a presence record must be a JSON object, got {msg!r}")
            except (codec.MessageError, ValueError) as err:
                bad[cls] += 1
                report.errors.setdefault(cls, f"{m.key}: {err}")
                continue
            conv.handle(m.key, cls, msg)
            converted[cls] += 1
            if cls == "result":
                result_msg = msg
        if not inputs:
            why = "" if complete else ", its recorder stopped before its first chunk was complete"
            raise RecordingError(f"{path}: an empty recording (no messages{why}): nothing to convert")
        assert conv is not None
        conv.flush_metrics()
        report.input_counts = dict(sorted(inputs.items()))
        report.converted = dict(sorted(converted.items()))
        report.undecodable = dict(sorted(bad.items()))
        report.skipped = dict(sorted(skipped.items()))
        report.drones = sorted(conv.drones)
        report.sim_span_s = ((conv.first_ns or 0) / 1e9, conv.now_ns / 1e9)
        result_text, result = _result(path, result_msg)
        out_meta = {name: dict(values) for name, values in metadata.items()}
        if result is not None:
            out_meta["result"] = result_summary(result)
        out_meta["conversion"] = {
            "converter": "pcswarm launch/viewing/foxglove_mcap.py",
            "recording": path.name,
            "recording_complete": json.dumps(complete),
            "clock": "sim time: log times are the messages' t, nanoseconds from t = 0",
            "input_counts": json.dumps(report.input_counts),
            "converted": json.dumps(report.converted),
            "skipped": json.dumps(report.skipped),
            "undecodable": json.dumps(report.undecodable),
        }
        writer.finish(out_meta, [(RESULT_NAME, result_text.encode())] if result_text else [])
        ok = True
    finally:
        if not ok:
            writer.abort()
            part.unlink(missing_ok=True)
    os.replace(part, out)
    report.out_bytes = out.stat().st_size
    report.wall_s = time.monotonic() - start
    return report


def radius_of(metadata: Mapping[str, Mapping[str, str]]) -> float:
    """The drone radius d of the run's metadata (the launcher writes it), else the default."""
    raw = metadata.get("run", {}).get("radius")
    try:
        d = float(json.loads(raw)) if raw is not None else DEFAULT_RADIUS_M
    except (TypeError, ValueError):
        return DEFAULT_RADIUS_M
    return d if math.isfinite(d) and d > 0 else DEFAULT_RADIUS_M


def _result(path: Path, result_msg: Mapping[str, Any] | None) -> tuple[str | None, dict[str, Any] | None]:
    """(text, parsed) of the run's result: RUN/result.json beside the recording when it parses, else
    the world's result message."""
    candidate = path.parent / RESULT_NAME
    texts = []
    if candidate.is_file():
        texts.append(candidate.read_text())
    if result_msg is not None:
        texts.append(str(result_msg["json"]))
    for text in texts:
        try:
            parsed = json.loads(text)
        except ValueError:
            continue
        if isinstance(parsed, dict):
            return text, parsed
    return None, None
