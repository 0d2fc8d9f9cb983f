"""Layer routes: an agent subscribes to the GNN-layer keys of the drones near it only.

Why: with one `swarm/*/layer$*` subscription every agent receives every drone's five layer messages per
tick and throws the far ones away after decoding them (~900 deliveries per agent per second at
16 drones). Zenoh routes a put only to the sessions that declared a matching subscription, so a
subscription per neighbour (`swarm/<j>/layer$*`) filters before the message leaves the publisher's
router and before Python sees it. The keys stay `swarm/<id>/layer<k>`.

Who is near comes from the world's poses (`swarm/world/poses`, one small message per tick). A drone is
routed once it is within `reach_m` (the sensing radius R plus a margin that covers the ticks a route
takes to be declared while drones close in) and unrouted beyond `release_m` (hysteresis, so a drone
at the edge does not make the agent declare and undeclare every tick).

Start-up: until routes have been in place for `handover_ticks` poses, a wildcard subscription stays up as
well, so that no layer message of the first ticks is missed while the first routes propagate (a
message heard twice replaces itself in the neighbour table). Pure bookkeeping over `Bus.subscribe`: no
zenoh import.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from comms import keys
from comms.bus import Bus, Subscription

LayerHandler = Callable[[str, dict], None]

# Layer routing schemes an agent can run: "neighbours" (this module) or "all" (one wildcard: every
# drone's layers; kept as the baseline benchmarks compare against).
LAYER_ROUTES = ("neighbours", "all")

# How many ticks ahead of need a route is declared: a route is asked for when the poses of tick t arrive
# and must be in place when the neighbour publishes its layers of tick t+1 at the latest; two ticks
# leave one tick of slack for the poses' delivery and the declaration's propagation.
LEAD_TICKS = 2


@dataclass(frozen=True)
class RouteConfig:
    """reach_m: route a drone at or within this distance; release_m: unroute it beyond this one
    (>= reach_m); handover_ticks: poses with routes in place before the start-up wildcard goes."""

    reach_m: float
    release_m: float
    handover_ticks: int = 2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.reach_m) and self.reach_m > 0):
            raise ValueError(f"RouteConfig.reach_m must be positive metres, got {self.reach_m!r}")
        if not (np.isfinite(self.release_m) and self.release_m >= self.reach_m):
            raise ValueError(
                f"RouteConfig.release_m must be finite metres >= reach_m ({self.reach_m}), "
                f"got {self.release_m!r}"
            )
        if int(self.handover_ticks) < 1:
            raise ValueError(f"RouteConfig.handover_ticks must be >= 1, got {self.handover_ticks!r}")

    @classmethod
    def for_drones(cls, sensing_range_m: float, v_max: Iterable[float], tick_dt_s: float) -> RouteConfig:
        """Reach R plus what two drones flying head-on at full speed close in `LEAD_TICKS` ticks, plus
        half a metre; release one more such margin out. The default scene (R 4 m, 3.5 m/s per axis,
        15 Hz): reach 6.1 m, release 8.2 m."""
        speed = float(np.linalg.norm(np.asarray(list(v_max), float)))
        margin = 2.0 * speed * float(tick_dt_s) * LEAD_TICKS + 0.5
        return cls(reach_m=sensing_range_m + margin, release_m=sensing_range_m + 2 * margin)


class LayerRoutes:
    """The per-neighbour layer subscriptions of agent `own_id`, kept in step with the world's poses.

    `follow(tick, ids, positions)` (the node calls it from its poses handler) declares and undeclares
    routes; `handler(key, msg)` receives the layer messages of routed drones (and, during start-up, of
    every drone). Thread-safe."""

    def __init__(self, bus: Bus, own_id: int, handler: LayerHandler, config: RouteConfig) -> None:
        self.bus, self.own_id, self.handler, self.config = bus, own_id, handler, config
        self._lock = threading.Lock()
        self._routes: dict[int, Subscription] = {}
        self._routed_at: dict[int, float] = {}  # time.monotonic() of each route's declaration
        self._wildcard: Subscription | None = bus.subscribe("layer", keys.ALL_LAYERS, handler)
        self._first_routed_tick: int | None = None
        self.declared = 0  # routes declared so far (a diagnostic, in the agent's stats)
        self.released = 0

    def routed(self) -> set[int]:
        """The drones whose layer messages this agent is subscribed to now."""
        with self._lock:
            return set(self._routes)

    def routed_since(self) -> dict[int, float]:
        """The routed drones, each with the time.monotonic() its route was declared at: a drone's
        messages can only be expected since then."""
        with self._lock:
            return dict(self._routed_at)

    @property
    def wildcard_up(self) -> bool:
        with self._lock:
            return self._wildcard is not None

    def follow(self, tick: int, ids: np.ndarray, positions: np.ndarray) -> None:
        """Route the drones of a poses message that are within reach, unroute those beyond release."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        mine = np.flatnonzero(ids == self.own_id)
        if mine.size == 0:
            return  # the world does not list this agent (yet): nothing to measure from
        distance = np.linalg.norm(positions - positions[mine[0]], axis=1)
        with self._lock:
            routed = set(self._routes)
        near = {int(j) for j, d in zip(ids, distance, strict=True) if d <= self.config.reach_m}
        far = {int(j) for j, d in zip(ids, distance, strict=True) if d > self.config.release_m}
        near.discard(self.own_id)
        # Declared outside the lock: Bus.subscribe talks to zenoh; only this (poses) thread changes routes.
        added = {j: self.bus.subscribe("layer", keys.layers_of(j), self.handler) for j in near - routed}
        gone = routed & far
        declared_at = time.monotonic()
        with self._lock:
            self._routes.update(added)
            self._routed_at.update(dict.fromkeys(added, declared_at))
            dropped = [self._routes.pop(j) for j in gone]
            for j in gone:
                del self._routed_at[j]
            self.declared += len(added)
            self.released += len(dropped)
            if self._first_routed_tick is None:
                self._first_routed_tick = int(tick)
            wildcard = None
            if self._wildcard is not None and tick - self._first_routed_tick >= self.config.handover_ticks:
                wildcard, self._wildcard = self._wildcard, None
        for sub in dropped:
            sub.close()
        if wildcard is not None:
            wildcard.close()

    def close(self) -> None:
        with self._lock:
            subs = list(self._routes.values()) + ([self._wildcard] if self._wildcard is not None else [])
            self._routes.clear()
            self._routed_at.clear()
            self._wildcard = None
        for sub in subs:
            sub.close()
