"""Message schemas of the wire contract (one per kind) and the status vocabularies.

`codec.py` validates every message against these schemas on encode and on decode; nodes use the enums
in messages, logs and result files alike. Pure data: no Zenoh here.

Obstacles message ("obstacles", privileged, read by the expert only)
--------------------------------------------------------------------
K obstacles, row i of every array describes obstacle i, all at sim time `t`:

- `shapes` int (K,): `ObstacleShape` code: 0 sphere, 1 box (axis-aligned), 2 cylinder.
- `centers` float (K, 3): world-frame centre at time `t` (for a moving obstacle: where it is now).
- `sizes` float (K, 3), metres, by shape:
  sphere `[radius, 0, 0]`; box `[half_x, half_y, half_z]`; cylinder `[radius, half_length, 0]`.
- `axes` float (K, 3): unit axis of a cylinder; `[0, 0, 1]` for spheres and boxes (unused).
- `motion` float (K, OBSTACLE_MOTION_P), columns named by `MotionColumn`:
  `code` (`MotionKind`: 0 static, 1 trefoil), `base_x, base_y, base_z` (centre of the path: where the
  obstacle would be at phase 0 offset 0, i.e. the scenario's `center`), `width` (m, size of the path),
  `speed` (m/s along the path), `phase` (rad at t = 0). A static obstacle has code 0 and its base equal
  to its centre, other columns 0. The path function itself (trefoil position at time t from these
  columns) is defined once, in `world/`, next to the code that moves the obstacles.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum, StrEnum

SCHEMA_VERSION = 1  # the "v" field of every message; a decoder rejects newer versions
# Trajectories travel with micrometre resolution. ProxQP's solutions vary in their last bits with heap
# alignment (Eigen's vectorised loops), so unrounded control points would make sim-time runs differ
# from one process start to the next; a 1e-6 m grid absorbs that (a last-bit difference crosses a grid
# boundary about once in 1e8 numbers) and is far below any physical scale here.
WIRE_QUANTUM_M = 1e-6
N_CONTROL_POINTS = 10  # trajectory control points per axis (clamped uniform cubic B-spline)
MAX_SCAN_POINTS = 1500
MAX_FEATURES = 64  # G: encoded features per GNN layer (5 in the paper)
MAX_AGENTS = 4096
MAX_OBSTACLES = 4096
MAX_SHORT_STR = 256
MAX_RESULT_JSON = 16 * 1024 * 1024


class PlanStatus(StrEnum):
    """How the agent's plan came about (the "status" of a traj message)."""

    OK = "ok"  # QP solved with every row
    FALLBACK = "fallback"  # learned row g dropped, limits kept
    BRAKING = "braking"  # even the limits-only QP failed: braking trajectory from the current state
    PREVIOUS = "previous"  # expert: no feasible plan, keeps flying the previous one


class AgentStatus(StrEnum):
    """The world's view of an agent (poses.statuses, result files)."""

    FLYING = "flying"
    REACHED = "reached"
    COLLIDED = "collided"
    KILLED = "killed"  # fault injection killed it
    LOST = "lost"  # its liveliness token vanished
    TIMED_OUT = "timed_out"


class EventKind(StrEnum):
    """The "kind" of an event message."""

    COLLISION = "collision"
    BREACH = "breach"  # a drone entered the 2d planning margin of an obstacle (no contact)
    REACHED = "reached"
    KILLED = "killed"
    LOST = "lost"
    TIMEOUT = "timeout"
    HUNG = "hung"  # the drone's trajectory ran out with no newer commit: the world brakes it to rest
    RESUMED = "resumed"  # a hung drone's agent committed again and the world took the new trajectory


class ClockMode(StrEnum):
    """How the world's clock advances (docs/architecture.md, The tick)."""

    REALTIME = "realtime"  # against the wall clock; agents plan when a scan arrives
    SIMTIME = "simtime"  # tick by tick, waiting for each live agent's trajectory


class ObstacleShape(IntEnum):
    SPHERE = 0
    BOX = 1
    CYLINDER = 2


class MotionKind(IntEnum):
    STATIC = 0
    TREFOIL = 1


class MotionColumn(IntEnum):
    """Column index into the obstacles message's `motion` (K, OBSTACLE_MOTION_P) array."""

    CODE = 0
    BASE_X = 1
    BASE_Y = 2
    BASE_Z = 3
    WIDTH = 4
    SPEED = 5
    PHASE = 6


OBSTACLE_MOTION_P = len(MotionColumn)


# --- field specifications ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Int:
    min: int | None = None
    max: int | None = None


@dataclass(frozen=True)
class Float:
    """A finite float; `gt`/`ge` bound it from below."""

    gt: float | None = None
    ge: float | None = None


@dataclass(frozen=True)
class Str:
    choices: frozenset[str] | None = None
    max_len: int = MAX_SHORT_STR


@dataclass(frozen=True)
class StrList:
    """A list of strings whose length is the symbolic dim `length` (shared with arrays of the message)."""

    length: str
    choices: frozenset[str] | None = None
    max_len: int = MAX_SHORT_STR


@dataclass(frozen=True)
class Array:
    """A numpy array. dtype "float" accepts float32/float64 (finite only); "int" accepts int32/int64.

    `shape` entries are ints (fixed) or names of symbolic dims; a name must take the same value in every
    field of one message, within the schema's `dims` bounds.
    """

    dtype: str
    shape: tuple[int | str, ...]
    values: frozenset[int] | None = None  # allowed values of an int array (codes)
    fixed: bool = field(init=False, repr=False, compare=False)  # no symbolic dims

    def __post_init__(self) -> None:
        if self.dtype not in ("float", "int"):
            raise ValueError(f"Array dtype must be 'float' or 'int', got {self.dtype!r}")
        object.__setattr__(self, "fixed", all(isinstance(d, int) for d in self.shape))


@dataclass(frozen=True)
class JsonStr:
    """A string that parses as a JSON object."""

    max_len: int = MAX_RESULT_JSON


FieldSpec = Int | Float | Str | StrList | Array | JsonStr


@dataclass(frozen=True)
class Schema:
    kind: str
    fields: Mapping[str, FieldSpec]
    dims: Mapping[str, tuple[int, int]] = field(default_factory=dict)  # symbolic dim -> (min, max)
    version: int = SCHEMA_VERSION
    # Must-arrive messages are published with blocking congestion control; the rest (newest wins)
    # may be dropped by Zenoh under congestion rather than stall the publisher.
    reliable: bool = False


def _choices(enum: type[Enum]) -> frozenset[str]:
    return frozenset(str(m.value) for m in enum)


_VEC3 = Array("float", (3,))
_TICK = Int(min=0)
_TIME = Float()

SCHEMAS: dict[str, Schema] = {
    s.kind: s
    for s in [
        Schema(
            "scan",
            {
                "tick": _TICK,
                "t": _TIME,
                "points": Array("float", ("m", 3)),  # world-frame offsets from the drone
                "position": _VEC3,
                "velocity": _VEC3,
                "acceleration": _VEC3,
                "quaternion": Array("float", (4,)),  # (w, x, y, z)
                "goal": _VEC3,  # world frame
            },
            dims={"m": (0, MAX_SCAN_POINTS)},
        ),
        Schema(
            "layer",
            {"tick": _TICK, "position": _VEC3, "features": Array("float", ("G",))},
            dims={"G": (1, MAX_FEATURES)},
        ),
        Schema(
            "traj",
            {
                "tick": _TICK,
                "t0": _TIME,
                "duration": Float(gt=0.0),
                "control_points": Array("float", (N_CONTROL_POINTS, 3)),  # world frame
                "status": Str(_choices(PlanStatus)),
                "plan_ms": Float(ge=0.0),  # planning latency
            },
            reliable=True,
        ),
        Schema(
            "clock",
            {"tick": _TICK, "t": _TIME, "mode": Str(_choices(ClockMode))},
            reliable=True,
        ),
        Schema(
            "poses",
            {
                "tick": _TICK,
                "t": _TIME,
                "ids": Array("int", ("N",)),
                "positions": Array("float", ("N", 3)),
                "velocities": Array("float", ("N", 3)),
                "statuses": StrList("N", _choices(AgentStatus)),
            },
            dims={"N": (0, MAX_AGENTS)},
        ),
        Schema(
            "event",
            {
                # -1: not tied to a world tick (the launcher's kill notices on keys.LAUNCH_KILLS).
                "tick": Int(min=-1),
                "t": _TIME,
                "kind": Str(_choices(EventKind)),
                "agent": Int(min=0),
                "partner": Str(),  # e.g. "agent:3", "obstacle:12", "" when none
                "detail": Str(max_len=4096),
            },
            reliable=True,
        ),
        Schema("result", {"json": JsonStr()}, reliable=True),
        Schema(
            "stop",
            {
                # The launcher's notice on keys.LAUNCH_STOPS for an agent on another host: its host's
                # launcher SIGSTOPs it and SIGCONTs it `duration_s` wall seconds later.
                "tick": _TICK,  # the world's clock when the launcher asked (what its result records)
                "t": _TIME,
                "agent": Int(min=0),
                "duration_s": Float(gt=0.0),  # wall seconds: a hang is a wall-clock fault
                "detail": Str(max_len=4096),  # who asked, e.g. "launch/swarm.py --stop"
            },
            reliable=True,
        ),
        Schema(
            "obstacles",
            {
                "tick": _TICK,
                "t": _TIME,
                "shapes": Array("int", ("K",), frozenset(int(s) for s in ObstacleShape)),
                "centers": Array("float", ("K", 3)),
                "sizes": Array("float", ("K", 3)),
                "axes": Array("float", ("K", 3)),
                "motion": Array("float", ("K", OBSTACLE_MOTION_P)),
            },
            dims={"K": (0, MAX_OBSTACLES)},
        ),
    ]
}

KINDS = tuple(SCHEMAS)


def schema(kind: str) -> Schema:
    """The schema of a kind; KeyError listing the valid kinds otherwise."""
    try:
        return SCHEMAS[kind]
    except (KeyError, TypeError):
        raise KeyError(f"unknown message kind {kind!r}; valid kinds: {', '.join(KINDS)}") from None
