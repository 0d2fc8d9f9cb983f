"""The world core: one MuJoCo model of an expanded scenario, advanced tick by tick. It tracks each
drone's committed B-spline, moves the dynamic obstacles on their trefoils, scans a LiDAR per drone,
detects contacts and goal arrivals, and writes the result file. No Zenoh: `world/node.py` adapts it.

Rules (also in world/README.md): an agent flies until it reaches its goal (centre within the scenario's
goal tolerance), collides (it stops where it touched; its hull leaves the other drones' scans and the
contact checks), is killed or lost (its tracker keeps flying the last committed trajectory, then
holds (killed) or brakes to rest (lost): a non-cooperative obstacle to the others), or times out. Only
flying agents are judged; reached, killed and lost drones stay in the air as partners for the others.

Hung agents: a drone whose agent lets its committed trajectory run out (no newer commit taking over by
the trajectory's end) while it is flying or lost is braked from its end state, along its velocity, at
the largest deceleration within limits.a_max on every axis, to rest, and hovers there; the world marks
it `hung` (once per hang) and `resumed` when a commit with trajectory left takes over. Reached and
killed drones keep the old hold at the end point (see `_BRAKED`).

Crazyflie mode (`dynamics: crazyflie`): MuJoCo steps the free-joint Crazyflies at the scenario's
physics_dt and a geometric SE(3) controller per drone (`world.controller`) tracks the committed
trajectory on thrust and three body moments within the rotors' limits; every state the world reports is
the simulated body's. A drone that tilts past 90 degrees (flipped) or reaches the ground (`ground_z`)
has collided, with partner 'flip' or 'ground'.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from comms import obstacle_geometry
from comms.messages import AgentStatus, EventKind, MotionColumn, MotionKind, ObstacleShape
from comms.trajectory import N_CONTROL_POINTS, BSpline
from world.collisions import ObstacleGeometry, check_contacts
from world.controller import LeeController, Reference
from world.lidar import Lidar
from world.model import GROUP_VISUAL, build_model
from world.scenarios import ExpandedScenario

RESULT_SCHEMA_VERSION = 1
# How far outside the generator's region (the forest's sphere, the corridor's box) a drone must be
# to count as flying round the scene rather than through it: the corridor's end space is 1 m.
OUTSIDE_TOLERANCE_M = 1.0
GRAVITY = 9.81
# A body z axis below the horizon: the drone is upside down (thrust pulls it down); no tracking left.
FLIP_TILT_RAD = math.pi / 2
# Statuses whose drone is braked past its trajectory's end. Flying: the agent is silent (hung, deadlocked,
# partitioned). Lost: what a hung agent becomes after one liveliness lease (docs/architecture.md), so
# without it a SIGSTOPped agent would still stop dead. Reached and killed drones keep the old hold
# at rest; a drone already braking keeps braking whatever its status becomes.
_BRAKED = (AgentStatus.FLYING, AgentStatus.LOST)


@dataclass(frozen=True)
class Event:
    """Something that happened to `agent` during tick `tick` (the tick counter after the advance),
    at sim time `t`. `partner` names the other party: 'agent:<j>' or 'obstacle:<k>'. Kinds used:
    COLLISION, BREACH (entering the 2d safety margin of an obstacle), REACHED, KILLED, LOST, TIMEOUT,
    HUNG (its trajectory ran out: braked to rest), RESUMED (`comms.messages.EventKind`, a str Enum:
    write `kind.value`)."""

    tick: int
    t: float
    kind: EventKind
    agent: int
    partner: str | None = None
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "t": self.t,
            "kind": self.kind.value,
            "agent": self.agent,
            "partner": self.partner or "",
            "detail": self.detail,
        }


@dataclass(frozen=True)
class AgentState:
    """What a drone knows of itself (paper, assumption 2), world frame; quaternion (w, x, y, z)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    quaternion: np.ndarray
    goal: np.ndarray


@dataclass(frozen=True)
class _Brake:
    """A straight stop from (p0, v0) at t0: constant deceleration `decel` (m/s^2) against v0 for `duration`
    s, then at rest where it stopped. `decel` is the largest magnitude whose every axis is within a_max."""

    t0: float
    p0: np.ndarray
    direction: np.ndarray  # unit vector of v0 (zero when v0 is)
    speed: float
    decel: float
    duration: float

    @classmethod
    def from_state(cls, t0: float, p0: np.ndarray, v0: np.ndarray, a_max: np.ndarray) -> _Brake:
        speed = float(np.linalg.norm(v0))
        if speed < 1e-12:  # already at rest: nothing to brake
            return cls(t0, p0.copy(), np.zeros(3), 0.0, 0.0, 0.0)
        u = v0 / speed
        # Along u, axis k needs decel |u_k|: the binding axis is the one with the least a_max_k / |u_k|.
        moving = np.abs(u) > 0
        decel = float(np.min(a_max[moving] / np.abs(u[moving])))
        return cls(t0, p0.copy(), u, speed, decel, speed / decel)

    @property
    def rest_t(self) -> float:
        return self.t0 + self.duration

    def evaluate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.clip(times - self.t0, 0.0, self.duration)
        braking = (times - self.t0) < self.duration
        # Written along u (speed - decel tau >= 0) so the velocity never overshoots zero by rounding.
        s = self.speed * tau - 0.5 * self.decel * tau * tau
        sdot = np.where(braking, self.speed - self.decel * tau, 0.0)
        p = self.p0[None] + s[:, None] * self.direction[None]
        v = sdot[:, None] * self.direction[None]
        a = np.where(braking, -self.decel, 0.0)[:, None] * self.direction[None]
        return p, v, a


@dataclass(frozen=True)
class _Commit:
    t0: float
    control_points: np.ndarray  # (10, 3) world frame
    duration: float
    spline: BSpline
    a_max: np.ndarray  # (3,) the scenario's limits, for the brake past the end

    @property
    def end(self) -> float:
        return self.t0 + self.duration

    @cached_property
    def brake(self) -> _Brake:
        """The brake past the end, from the spline's end state (lazy: most commits are superseded first)."""
        end = np.array([self.duration])
        p = self.spline.evaluate(self.control_points, end, 0)[0]
        v = self.spline.evaluate(self.control_points, end, 1)[0]
        return _Brake.from_state(self.end, p, v, self.a_max)

    def evaluate(self, times: np.ndarray, brake: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = times - self.t0
        p = self.spline.evaluate(self.control_points, tau, 0)
        v = self.spline.evaluate(self.control_points, tau, 1)
        a = self.spline.evaluate(self.control_points, tau, 2)
        after = tau > self.duration
        if not after.any():
            return p, v, a
        if brake:  # a hung drone: decelerate to rest within a_max, then hover there
            p[after], v[after], a[after] = self.brake.evaluate(times[after])
        else:  # the old hold: the end point at rest (the clamped spline ends on the last control point)
            p[after] = self.control_points[-1]
            v[after] = 0.0
            a[after] = 0.0
        return p, v, a

    def jerk(self, times: np.ndarray) -> np.ndarray:
        """Jerk (T, 3) at `times`; zero past the end (the hold at rest and the constant-deceleration brake
        alike)."""
        tau = times - self.t0
        j = self.spline.evaluate(self.control_points, tau, 3)
        j[tau > self.duration] = 0.0
        return j


@dataclass
class _Agent:
    goal: np.ndarray
    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    status: AgentStatus = AgentStatus.FLYING
    active: _Commit | None = None
    pending: _Commit | None = None
    present: bool = True  # False once collided: out of scans and contact checks
    reached_t: float | None = None
    collisions: list[dict[str, Any]] = field(default_factory=list)
    min_obstacle: float = math.inf
    min_agent: float = math.inf
    breaches: int = 0
    breaching: set[int] = field(default_factory=set)
    killed: dict[str, Any] | None = None
    commits: int = 0
    hold: np.ndarray | None = None  # where it hovers before any commit (its start)
    hung: bool = False  # braking (or at rest) past its trajectory's end, until a new trajectory takes over
    hangs: list[dict[str, Any]] = field(default_factory=list)  # one record per hang, for the result
    flying_ticks: int = 0
    outside_ticks: int = 0  # of those, ticks ended more than OUTSIDE_TOLERANCE_M outside the region


def attitude_from_acceleration(acceleration: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a quadrotor following `acceleration` with zero yaw (differential
    flatness: the thrust axis is parallel to a + g e_z)."""
    thrust = np.asarray(acceleration, dtype=float) + np.array([0.0, 0.0, GRAVITY])
    norm = np.linalg.norm(thrust)
    if norm < 1e-6:  # free fall: attitude undefined, keep level
        return np.array([1.0, 0.0, 0.0, 0.0])
    z_b = thrust / norm
    # y_b = z_b x e_x and x_b = y_b x z_b, written out (np.cross costs more than the rest together).
    n = math.hypot(z_b[1], z_b[2])
    if n < 1e-6:  # thrust along x: any heading orthogonal to it
        y_b = np.array([-z_b[2], 0.0, z_b[0]]) / math.hypot(z_b[0], z_b[2])
        x_b = np.cross(y_b, z_b)
    else:
        y_b = np.array([0.0, z_b[2], -z_b[1]]) / n
        x_b = np.array([n * n, -z_b[1] * z_b[0], -z_b[2] * z_b[0]]) / n
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x_b, y_b, z_b]).reshape(-1))
    return quat


class World:
    """The world core for one run. `advance(dt)` moves time; agents interact through `commit` and
    read `state` and `scan`. Kinematic mode: perfect tracking of each committed B-spline. Crazyflie mode:
    MuJoCo physics with the SE(3) controller of `world.controller` on each drone's actuators; `state`
    is the simulated body's."""

    def __init__(self, expanded: ExpandedScenario) -> None:
        self.expanded = expanded
        self.scenario = expanded.scenario
        self.model, self.index = build_model(expanded)
        self.data = mujoco.MjData(self.model)
        sc = self.scenario
        self.n_agents = expanded.n_agents
        self.possible_agents = tuple(range(self.n_agents))
        self.tick_dt = 1.0 / sc.sensing.rate_hz
        self.physics_dt = min(sc.physics_dt, self.tick_dt)
        self.radius = sc.limits.radius
        self.a_max = np.array(sc.limits.a_max, dtype=float)
        self.goal_tolerance = sc.agents.goal_tolerance
        self.t = 0.0
        self.tick = 0
        self.events: list[Event] = []
        self.lidar = Lidar(self.model, sc.sensing.rays, sc.sensing.range, sc.sensing.max_points)
        self._geometry = ObstacleGeometry.from_obstacles(expanded.obstacles)
        dyn = [ob for ob in expanded.obstacles if ob.is_dynamic]
        self._dyn_center = np.array([ob.center for ob in dyn], dtype=float).reshape(-1, 3)
        self._dyn_width = np.array([ob.motion.width for ob in dyn], dtype=float)
        self._dyn_speed = np.array([ob.motion.speed for ob in dyn], dtype=float)
        self._dyn_phase = np.array([ob.motion.phase for ob in dyn], dtype=float)
        self._dynamic = np.array(
            [k for k, ob in enumerate(expanded.obstacles) if ob.is_dynamic], dtype=np.int64
        )
        self._static_centers = np.array([ob.position(0.0) for ob in expanded.obstacles], dtype=float).reshape(
            -1, 3
        )
        self._agents = [
            _Agent(
                goal=np.array(g, dtype=float),
                position=np.array(s, dtype=float),
                hold=np.array(s, dtype=float),
            )
            for s, g in zip(expanded.starts, expanded.goals, strict=True)
        ]
        self.ground_z = sc.ground_z
        self._goals = np.array([a.goal for a in self._agents]).reshape(-1, 3)
        self.crazyflie = sc.dynamics == "crazyflie"
        self.controller: LeeController | None = None
        if self.crazyflie:
            self.controller = LeeController()
            idx = self.index
            self._qpos = idx.drone_qpos[:, None] + np.arange(7)  # (n, 7) free joint: position, quaternion
            self._qvel = idx.drone_qvel[:, None] + np.arange(6)  # (n, 6) world linear, body angular velocity
            self._ctrl = idx.drone_actuators.reshape(-1)
            self._frozen: dict[int, np.ndarray] = {}  # collided drones: the qpos where they stopped
            self._zeros_n = np.zeros(self.n_agents)  # yaw and yaw rate references: zero yaw, as kinematic
        # Crazyflie mode: position error against the reference while flying (sums, counts, max squared).
        self._err_sq_sum = np.zeros(self.n_agents)
        self._err_count = np.zeros(self.n_agents, dtype=np.int64)
        self._err_max_sq = np.zeros(self.n_agents)
        self._saturated_steps = np.zeros(self.n_agents, dtype=np.int64)
        if self.controller is not None:  # start in equilibrium: hover thrust on every drone
            self.data.ctrl[self.index.drone_actuators[:, 0]] = self.controller.mass * GRAVITY
        self._write_model_state(place_bodies=True)

    # --- reading -----------------------------------------------------------------------------

    def state(self, i: int) -> AgentState:
        a = self._agents[i]
        return AgentState(
            position=a.position.copy(),
            velocity=a.velocity.copy(),
            acceleration=a.acceleration.copy(),
            quaternion=a.quaternion.copy(),
            goal=a.goal.copy(),
        )

    def tracking(self, i: int) -> dict[str, float | None]:
        """Crazyflie mode: drone i's position error against its reference over the controller steps it
        flew (RMS and max, m; None before any), and the share of those steps its mixer saturated."""
        n = int(self._err_count[i])
        if n == 0:
            return {"tracking_rms_m": None, "tracking_max_m": None, "motor_saturation_share": 0.0}
        return {
            "tracking_rms_m": math.sqrt(float(self._err_sq_sum[i]) / n),
            "tracking_max_m": math.sqrt(float(self._err_max_sq[i])),
            "motor_saturation_share": int(self._saturated_steps[i]) / n,
        }

    def _flying_mask(self) -> np.ndarray:
        return np.array([a.status is AgentStatus.FLYING for a in self._agents])

    def status(self, i: int) -> AgentStatus:
        return self._agents[i].status

    def flying(self) -> list[int]:
        """The agents still flying (the roster is `possible_agents`)."""
        return [i for i, a in enumerate(self._agents) if a.status is AgentStatus.FLYING]

    def scan(self, i: int) -> np.ndarray:
        """Drone i's LiDAR scan now: (m, 3) float32 world-frame offsets from its centre; empty once it
        collided (no sensor left)."""
        if not self._agents[i].present:
            return np.zeros((0, 3), dtype=np.float32)
        return self.lidar.scan(self.data, int(self.index.drone_body[i]))

    def scans(self, agents: list[int], threads: int = 2) -> dict[int, np.ndarray]:
        """`scan` for several agents at once, spread over `threads` threads; keyed in `agents` order."""
        cast = dict(self.scans_each(agents, threads))
        return {i: cast[i] for i in agents}

    def scans_each(self, agents: list[int], threads: int = 2) -> Iterator[tuple[int, np.ndarray]]:
        """`scans`, one (agent, scan) at a time as each is cast (the world node sends each scan while
        the next are cast): first the agents with no sensor left (empty scans), then the others in
        the order their scans finish. Nothing may step the world until the iterator is exhausted."""
        present = [i for i in agents if self._agents[i].present]
        for i in agents:
            if not self._agents[i].present:
                yield i, np.zeros((0, 3), dtype=np.float32)
        bodies = [int(self.index.drone_body[i]) for i in present]
        for j, points in self.lidar.scan_each(self.data, bodies, threads):
            yield present[j], points

    def obstacle_centers(self, t: float | None = None) -> np.ndarray:
        """Every obstacle's centre at time t (default now): (k, 3)."""
        return self._centers_at(np.array([self.t if t is None else t]))[0]

    def _centers_at(self, times: np.ndarray) -> np.ndarray:
        """Every obstacle's centre at each of `times`: (T, k, 3), dynamic ones in one array operation."""
        centers = np.repeat(self._static_centers[None], len(times), axis=0)
        if self._dynamic.size:
            offsets = obstacle_geometry.trefoil_offset(
                self._dyn_width[None], self._dyn_speed[None], self._dyn_phase[None], times[:, None]
            )
            centers[:, self._dynamic] = self._dyn_center[None] + offsets
        return centers

    def poses(self) -> dict[str, Any]:
        """All bodies now, for `swarm/world/poses` and viewers."""
        return {
            "t": self.t,
            "tick": self.tick,
            "agent_positions": np.array([a.position for a in self._agents]),
            "agent_quaternions": np.array([a.quaternion for a in self._agents]),
            "agent_status": [a.status.value for a in self._agents],
            "obstacle_positions": self.obstacle_centers(),
        }

    def obstacle_snapshot(self) -> dict[str, Any]:
        """Privileged (expert only): every obstacle's exact shape and motion now, in the layout of the
        `obstacles` message (comms/messages.py): `shapes` (K,) ObstacleShape codes, `centers` (K, 3) at
        time t, `sizes` (K, 3), `axes` (K, 3), `motion` (K, 7) columns MotionColumn (code, base xyz,
        width, speed, phase). `obstacle_geometry.motion_positions(motion, t)` gives the centres at any
        time t."""
        obstacles = self.expanded.obstacles
        k = len(obstacles)
        shapes = np.zeros(k, dtype=np.int64)
        sizes = np.zeros((k, 3))
        axes = np.tile([0.0, 0.0, 1.0], (k, 1))
        motion = np.zeros((k, len(MotionColumn)))
        codes = {"sphere": ObstacleShape.SPHERE, "box": ObstacleShape.BOX, "cylinder": ObstacleShape.CYLINDER}
        base = [MotionColumn.BASE_X, MotionColumn.BASE_Y, MotionColumn.BASE_Z]
        for j, ob in enumerate(obstacles):
            shapes[j] = int(codes[ob.shape])
            if ob.shape == "sphere":
                sizes[j] = [ob.radius, 0.0, 0.0]
            elif ob.shape == "box":
                sizes[j] = ob.half_size
            else:
                sizes[j] = [ob.radius, ob.half_length, 0.0]
                axes[j] = ob.axis
            motion[j, base] = ob.center
            if ob.motion is not None:
                motion[j, MotionColumn.CODE] = int(MotionKind.TREFOIL)
                motion[j, MotionColumn.WIDTH] = ob.motion.width
                motion[j, MotionColumn.SPEED] = ob.motion.speed
                motion[j, MotionColumn.PHASE] = ob.motion.phase
        return {
            "tick": self.tick,
            "t": self.t,
            "shapes": shapes,
            "centers": self.obstacle_centers(),
            "sizes": sizes,
            "axes": axes,
            "motion": motion,
        }

    # --- acting --------------------------------------------------------------------------------

    def commit(self, i: int, t0: float, control_points: np.ndarray, duration: float) -> bool:
        """Agent i commits a trajectory: a clamped uniform cubic B-spline with world-frame control points
        (10, 3) over [t0, t0 + duration]. It takes over at t0 (at once if t0 is not in the future).
        Returns False (and changes nothing) for a collided agent or a commit older than the one
        flown; raises ValueError for malformed input."""
        cp = np.array(control_points, dtype=float)
        if cp.shape != (N_CONTROL_POINTS, 3) or not np.all(np.isfinite(cp)):
            raise ValueError(f"control points must be a finite (10, 3) array, got shape {cp.shape}")
        if not (math.isfinite(t0) and math.isfinite(duration) and duration > 0):
            raise ValueError(f"need a finite t0 and a positive duration, got t0={t0}, duration={duration}")
        a = self._agents[i]
        if not a.present or a.status in (AgentStatus.KILLED, AgentStatus.LOST):
            return False
        if a.active is not None and t0 < a.active.t0:
            return False
        c = _Commit(float(t0), cp, float(duration), BSpline(float(duration)), self.a_max)
        if t0 <= self.t:
            a.active, a.pending = c, None
        else:
            a.pending = c
        a.commits += 1
        return True

    def kill(self, i: int, reason: str = "killed") -> Event | None:
        """Mark agent i killed (its process died) or lost (unheard of). Its tracker keeps flying its last
        trajectory; past its end a lost drone is braked (a hung agent becomes lost after one lease), a
        killed one holds the end point, and one braking already keeps braking. Returns the event, or
        None if the agent had already finished."""
        kinds = {"killed": (AgentStatus.KILLED, EventKind.KILLED), "lost": (AgentStatus.LOST, EventKind.LOST)}
        if reason not in kinds:
            raise ValueError(f"reason must be 'killed' or 'lost', got {reason!r}")
        a = self._agents[i]
        if a.killed is None:
            a.killed = {"reason": reason, "t": self.t}
        if a.status is not AgentStatus.FLYING:
            return None
        status, kind = kinds[reason]
        a.status = status
        ev = Event(self.tick, self.t, kind, i)
        self.events.append(ev)
        return ev

    def done(self) -> bool:
        """Every agent finished one way or another, or the timeout passed."""
        return self.t >= self.scenario.timeout_s - 1e-9 or all(
            a.status is not AgentStatus.FLYING for a in self._agents
        )

    def advance(self, dt: float | None = None) -> list[Event]:
        """Move time by dt (default one tick, 1 / rate) in inner steps of at most physics_dt: track (or, in
        Crazyflie mode, control and step the physics), move obstacles, check contacts, margins, flips,
        the ground and goals at every inner step. Returns its events."""
        dt = self.tick_dt if dt is None else float(dt)
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        n_sub = max(1, math.ceil(dt / self.physics_dt - 1e-9))
        times = self.t + dt * np.arange(1, n_sub + 1) / n_sub
        tick = self.tick + 1
        events: list[Event] = []
        # Whether a drone is braked past its trajectory's end is decided at the tick's start (its status
        # then, or a hang already under way), for the tracker and the hang marks alike: deterministic.
        brake = [a.hung or a.status in _BRAKED for a in self._agents]
        present_before = [a.present for a in self._agents]
        flying_before = [i for i, a in enumerate(self._agents) if a.status is AgentStatus.FLYING]

        if self.crazyflie:
            # The controller acts at the start of each step, on the reference at that instant.
            ctrl_times = self.t + dt * np.arange(n_sub) / n_sub
            refs = [self._reference(a, ctrl_times, b) for a, b in zip(self._agents, brake, strict=True)]
            jerks = np.stack([self._jerk(a, ctrl_times) for a in self._agents])  # (n, T, 3); brake: zero
            stacked = tuple(np.stack([r[k] for r in refs]) for k in range(3))
            self.model.opt.timestep = dt / n_sub
            prev_velocity = self.data.qvel[self._qvel[:, :3]].copy()
        else:
            refs = [self._reference(a, times, b) for a, b in zip(self._agents, brake, strict=True)]
        centers = self._centers_at(times)
        stop: list[int | None] = [None] * self.n_agents  # inner step at which a drone collided

        for s, ts in enumerate(times):
            ts = float(ts)
            crashes: dict[int, tuple[str, float, str]] = {}
            if self.crazyflie:
                prev_velocity = self.data.qvel[self._qvel[:, :3]].copy()
                positions, tilt = self._physics_step(stacked, jerks, s)
            else:
                positions = np.array(
                    [refs[i][0][s] if stop[i] is None else refs[i][0][stop[i]] for i in range(self.n_agents)]
                )
                tilt = None
            present = np.array([a.present for a in self._agents])
            rep = check_contacts(positions, self.radius, self._geometry, centers[s], present)
            flying = [i for i, a in enumerate(self._agents) if a.status is AgentStatus.FLYING]
            for i in flying:
                a = self._agents[i]
                a.min_obstacle = min(a.min_obstacle, float(rep.min_obstacle_distance[i]))
                a.min_agent = min(a.min_agent, float(rep.min_agent_distance[i]))
                if tilt is not None and tilt[i] > FLIP_TILT_RAD:
                    d = float(rep.min_obstacle_distance[i])
                    crashes[i] = ("flip", d, f"tilt {math.degrees(tilt[i]):.1f} deg")
                if self.ground_z is not None and positions[i, 2] - self.ground_z < self.radius:
                    h = float(positions[i, 2] - self.ground_z)
                    crashes[i] = ("ground", h, f"height {h:.3f} m")
            now_breaching: dict[int, set[int]] = {i: set() for i in flying}
            for i, k in rep.breaches:
                if i in now_breaching:
                    now_breaching[i].add(k)
            for i in flying:
                a = self._agents[i]
                for k in sorted(now_breaching[i] - a.breaching):
                    a.breaches += 1
                    d = float(rep.obstacle_distance[i, k])
                    events.append(
                        Event(
                            tick,
                            ts,
                            EventKind.BREACH,
                            i,
                            f"obstacle:{k}",
                            f"safety margin: distance {d:.3f} m",
                        )
                    )
                a.breaching = now_breaching[i]
            touched: dict[int, list[tuple[str, float, str]]] = {}
            for i, j in rep.agent_contacts:
                d = float(rep.agent_distance[i, j])
                touched.setdefault(i, []).append((f"agent:{j}", d, f"distance {d:.3f} m"))
                touched.setdefault(j, []).append((f"agent:{i}", d, f"distance {d:.3f} m"))
            for i, k in rep.obstacle_contacts:
                d = float(rep.obstacle_distance[i, k])
                touched.setdefault(i, []).append((f"obstacle:{k}", d, f"distance {d:.3f} m"))
            for i, crash in crashes.items():
                touched.setdefault(i, []).append(crash)
            for i in sorted(touched):
                a = self._agents[i]
                if a.status is not AgentStatus.FLYING:
                    continue
                for partner, d, detail in touched[i]:
                    a.collisions.append({"t": ts, "tick": tick, "with": partner, "distance": d})
                    events.append(Event(tick, ts, EventKind.COLLISION, i, partner, detail))
                a.status = AgentStatus.COLLIDED
                stop[i] = s
                if self.crazyflie:  # a wreck stays where it hit
                    self._frozen[i] = self.data.qpos[self._qpos[i]].copy()
            goal_distance = np.sqrt(_dot_rows(positions - self._goals, positions - self._goals))
            for i in flying:
                a = self._agents[i]
                if a.status is AgentStatus.FLYING and goal_distance[i] <= self.goal_tolerance:
                    a.status, a.reached_t = AgentStatus.REACHED, ts
                    events.append(Event(tick, ts, EventKind.REACHED, i, None, f"travel time {ts:.3f} s"))
            for i in range(self.n_agents):
                if stop[i] is not None and self._agents[i].present:
                    self._agents[i].present = False  # out of later checks, even within this tick

        t_end = float(times[-1])
        for i, a in enumerate(self._agents):  # before the pending commits take over below
            if present_before[i]:
                until = t_end if stop[i] is None else float(times[stop[i]])  # a wreck hangs no more
                events += self._hang_events(i, a, tick, self.t, until, brake[i])
        if self.crazyflie:
            self._read_bodies(prev_velocity, dt / n_sub)
        for i, a in enumerate(self._agents):
            p, v, acc = refs[i]
            if stop[i] is not None:
                if not self.crazyflie:
                    a.position = p[stop[i]].copy()
                a.velocity, a.acceleration = np.zeros(3), np.zeros(3)
                a.active = a.pending = None
            elif a.present:
                if not self.crazyflie:
                    a.position, a.velocity, a.acceleration = p[-1].copy(), v[-1].copy(), acc[-1].copy()
                if a.pending is not None and a.pending.t0 <= t_end:
                    a.active, a.pending = a.pending, None
            if not self.crazyflie:
                a.quaternion = attitude_from_acceleration(a.acceleration)
        self._count_outside(flying_before)
        self.t, self.tick = t_end, tick
        if self.t >= self.scenario.timeout_s - 1e-9:
            for i, a in enumerate(self._agents):
                if a.status is AgentStatus.FLYING:
                    a.status = AgentStatus.TIMED_OUT
                    events.append(Event(tick, self.t, EventKind.TIMEOUT, i))
        self._write_model_state()
        # In time order within the tick (the hang marks were computed apart; the sort is stable, so the
        # other events keep their order).
        events.sort(key=lambda e: e.t)
        self.events.extend(events)
        return events

    def _count_outside(self, agents: list[int]) -> None:
        """Count, for the agents that flew this tick, whether it ended outside the generator's
        region (the flight round the outside of a scene, rather than through it)."""
        if not agents:
            return
        region = self.expanded.region
        outside = (
            np.zeros(len(agents), bool)
            if region is None
            else region.distance_outside(np.array([self._agents[i].position for i in agents]))
            > OUTSIDE_TOLERANCE_M
        )
        for i, out in zip(agents, outside, strict=True):
            self._agents[i].flying_ticks += 1
            self._agents[i].outside_ticks += int(out)

    def _hang_events(
        self, i: int, a: _Agent, tick: int, t_from: float, t_to: float, brake: bool
    ) -> list[Event]:
        """Agent i's hang marks over (t_from, t_to], from the commits the tracker flies there (the same
        switch as `_reference`: the active one, then the pending one from its t0). `hung` where a flown
        trajectory runs out with none newer taking over and the drone is braked (`brake`); `resumed` where a
        commit with trajectory left takes over a hung drone. Updates `a.hung` and `a.hangs`."""
        segments: list[tuple[_Commit, float]] = []
        if a.active is not None:
            segments.append((a.active, t_from))
        if a.pending is not None and a.pending.t0 <= t_to:
            segments.append((a.pending, max(a.pending.t0, t_from)))
        out: list[Event] = []
        for k, (c, start) in enumerate(segments):
            switch = segments[k + 1][1] if k + 1 < len(segments) else math.inf
            # A hung drone's old commit ended before t_from, so one with trajectory left at `start` is new;
            # re-committing an ended trajectory (the expert's kept plan) leaves the drone hung.
            if a.hung and c.end > start:
                a.hung = False
                hang = a.hangs[-1]
                hang["resumed_t"] = start
                detail = f"after {start - hang['t']:.3f} s hung"
                out.append(Event(tick, start, EventKind.RESUMED, i, None, detail))
            begin = max(c.end, start)
            if brake and not a.hung and begin < min(switch, t_to):
                a.hung = True
                b = c.brake
                a.hangs.append(
                    {
                        "t": begin,
                        "tick": tick,
                        "speed_mps": b.speed,
                        "deceleration_mps2": b.decel,
                        "rest_t": b.rest_t,
                        "resumed_t": None,
                    }
                )
                detail = (
                    f"no newer commit at its trajectory's end: braking from {b.speed:.3f} m/s at "
                    f"{b.decel:.3f} m/s^2, at rest at t {b.rest_t:.3f} s"
                )
                out.append(Event(tick, begin, EventKind.HUNG, i, None, detail))
        return out

    def _physics_step(
        self, refs: tuple[np.ndarray, np.ndarray, np.ndarray], jerks: np.ndarray, s: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Crazyflie mode, inner step s: run the controller on every drone's body state against its
        reference, step MuJoCo once, hold the wrecks. Returns the drones' positions (n, 3) and tilts (n,)
        (angle between body and world z, rad) after the step."""
        assert self.controller is not None
        d = self.data
        q = d.qpos[self._qpos]
        qv = d.qvel[self._qvel]
        rotation = _quat_to_matrices(q[:, 3:7])
        ref = Reference(
            refs[0][:, s], refs[1][:, s], refs[2][:, s], jerks[:, s], self._zeros_n, self._zeros_n
        )
        cmd = self.controller.compute(q[:, :3], qv[:, :3], rotation, qv[:, 3:6], ref)
        d.ctrl[self._ctrl] = cmd.wrench.reshape(-1)
        err_sq = _dot_rows(cmd.position_error, cmd.position_error)
        flying = self._flying_mask()
        self._err_sq_sum += np.where(flying, err_sq, 0.0)
        self._err_count += flying
        self._err_max_sq = np.maximum(self._err_max_sq, np.where(flying, err_sq, 0.0))
        self._saturated_steps += flying & cmd.saturated
        mujoco.mj_step(self.model, d)
        for i, qpos in self._frozen.items():
            d.qpos[self._qpos[i]] = qpos
            d.qvel[self._qvel[i]] = 0.0
        q = d.qpos[self._qpos]
        quat = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        # Body z . world z = 1 - 2 (x^2 + y^2) for a unit quaternion (w, x, y, z).
        cos_tilt = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
        return q[:, :3].copy(), np.arccos(np.clip(cos_tilt, -1.0, 1.0))

    def _read_bodies(self, prev_velocity: np.ndarray, step: float) -> None:
        """Crazyflie mode: what every drone reports is its simulated body: position, velocity, the
        acceleration over the last inner step and its attitude."""
        q = self.data.qpos[self._qpos]
        v = self.data.qvel[self._qvel[:, :3]]
        for i, a in enumerate(self._agents):
            a.position = q[i, :3].copy()
            a.quaternion = q[i, 3:7] / np.linalg.norm(q[i, 3:7])
            if a.present:
                a.velocity = v[i].copy()
                a.acceleration = (v[i] - prev_velocity[i]) / step
            else:
                a.velocity, a.acceleration = np.zeros(3), np.zeros(3)

    # --- results -------------------------------------------------------------------------------

    def result(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The run's result (docs/architecture.md, "Results"), JSON-ready. `extra` (planner name, latency
        percentiles, message counts, ...) is merged at the top level; it may not override a world key
        except `planner`."""
        agents = []
        for i, a in enumerate(self._agents):
            agents.append(
                {
                    "id": i,
                    "status": a.status.value,
                    "reached": a.status is AgentStatus.REACHED,
                    "travel_time_s": a.reached_t,
                    "collided": bool(a.collisions),
                    "collisions": [dict(c) for c in a.collisions],
                    "min_distance_obstacles_m": _finite_or_none(a.min_obstacle),
                    "min_distance_agents_m": _finite_or_none(a.min_agent),
                    "margin_breaches": a.breaches,
                    "killed": None if a.killed is None else dict(a.killed),
                    "commits": a.commits,
                    # Each time the world braked it for want of a commit ({t, tick, speed_mps,
                    # deceleration_mps2, rest_t, resumed_t}); the outcome is judged as for any drone.
                    "hangs": [dict(h) for h in a.hangs],
                    # Share of its flying ticks it ended more than OUTSIDE_TOLERANCE_M outside the
                    # obstacle region (None: the scene has no region, or it never flew).
                    "outside_region_share": (
                        a.outside_ticks / a.flying_ticks
                        if self.expanded.region is not None and a.flying_ticks
                        else None
                    ),
                    "start": [float(x) for x in self.expanded.starts[i]],
                    "goal": [float(x) for x in a.goal],
                }
            )
            if self.crazyflie:  # how well the controller tracked the committed trajectory while flying
                agents[-1].update(self.tracking(i))
        counts = {s.value: sum(a.status is s for a in self._agents) for s in AgentStatus}
        reached = [a.reached_t for a in self._agents if a.reached_t is not None]
        out: dict[str, Any] = {
            "schema_version": RESULT_SCHEMA_VERSION,
            "scenario": self.scenario.name,
            "seed": self.expanded.seed,
            "planner": None,
            "dynamics": self.scenario.dynamics,
            "n_agents": self.n_agents,
            "n_obstacles": len(self.expanded.obstacles),
            "n_dynamic_obstacles": len(self._dynamic),
            "density": self.expanded.density,
            "success": all(a.status is AgentStatus.REACHED and not a.collisions for a in self._agents),
            "t_end": self.t,
            "ticks": self.tick,
            "timeout_s": self.scenario.timeout_s,
            "status_counts": counts,
            "mean_travel_time_s": float(np.mean(reached)) if reached else None,
            "agents": agents,
        }
        for key, value in (extra or {}).items():
            if key in out and key != "planner":
                raise ValueError(f"extra key {key!r} would override the world's own result field")
            out[key] = value
        return out

    # --- internals -----------------------------------------------------------------------------

    def _reference(
        self, a: _Agent, times: np.ndarray, brake: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tracker reference (position, velocity, acceleration) at `times`: (T, 3) each. Past a commit's
        end: the brake to rest if `brake`, else the hold at the end point."""
        n = len(times)
        if not a.present:
            return np.repeat(a.position[None], n, 0), np.zeros((n, 3)), np.zeros((n, 3))
        if a.active is None:  # before any commit: hover at the start
            hold = a.position if a.hold is None else a.hold
            p, v, acc = np.repeat(hold[None], n, 0), np.zeros((n, 3)), np.zeros((n, 3))
        else:
            p, v, acc = a.active.evaluate(times, brake)
        if a.pending is not None:
            later = times >= a.pending.t0
            if later.any():
                pp, pv, pa = a.pending.evaluate(times[later], brake)
                p[later], v[later], acc[later] = pp, pv, pa
        return p, v, acc

    def _jerk(self, a: _Agent, times: np.ndarray) -> np.ndarray:
        """Reference jerk (T, 3) at `times`, with the same commit switch as `_reference`."""
        out = np.zeros((len(times), 3))
        if not a.present:
            return out
        if a.active is not None:
            out = a.active.jerk(times)
        if a.pending is not None:
            later = times >= a.pending.t0
            if later.any():
                out[later] = a.pending.jerk(times[later])
        return out

    def _write_model_state(self, place_bodies: bool = False) -> None:
        """Push obstacle poses, drone poses (kinematic mode; Crazyflie mode only when `place_bodies`: the
        physics owns them) and the wrecks' LiDAR groups into the model, then recompute its kinematics."""
        m, d, idx = self.model, self.data, self.index
        if self._dynamic.size:
            d.mocap_pos[idx.obstacle_mocap[self._dynamic]] = self.obstacle_centers()[self._dynamic]
        for i, a in enumerate(self._agents):
            if not a.present:
                # A wreck stays where it hit for viewers but leaves the LiDAR's geom groups.
                m.geom_group[idx.drone_hull_geom[i]] = GROUP_VISUAL
            if idx.dynamics == "crazyflie":
                if not place_bodies:
                    continue
                q, v = idx.drone_qpos[i], idx.drone_qvel[i]
                d.qpos[q : q + 3], d.qpos[q + 3 : q + 7] = a.position, a.quaternion
                d.qvel[v : v + 3], d.qvel[v + 3 : v + 6] = a.velocity, 0.0
            else:
                d.mocap_pos[idx.drone_mocap[i]] = a.position
                d.mocap_quat[idx.drone_mocap[i]] = a.quaternion
        mujoco.mj_kinematics(m, d)


def _dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _quat_to_matrices(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3), body to world, of quaternions (n, 4) (w, x, y, z), normalised here."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_result(path: str | Path, result: dict[str, Any]) -> None:
    """Write a result dict as JSON atomically (temp file in the same folder, then os.replace):
    sorted keys, no NaN, nothing added (no timestamps unless the caller put them in)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = result_to_json(result, indent=2) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def result_to_json(result: dict[str, Any], indent: int | None = None) -> str:
    """The canonical JSON text of a result: sorted keys, no NaN, numpy values as plain numbers."""
    return json.dumps(result, sort_keys=True, indent=indent, allow_nan=False, default=_json_default)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, Enum):
        return x.value
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")
