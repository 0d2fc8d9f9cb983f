"""Neighbour table: the newest GNN-layer messages heard from each sender, and unit-delay aggregation.

Layer k at tick t aggregates neighbours' layer-k messages from tick t-1 (the paper's eq. (6), read as
in docs/decisions.md).
Pure Python/numpy; the agent node feeds it from Bus callbacks and reads it when it plans.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np

from comms.keys import N_LAYERS


@dataclass(frozen=True)
class NeighbourMessages:
    """What one neighbour sent for the tick being planned: all layers, in layer order."""

    sender: int
    ticks: tuple[int, ...]  # tick of each layer's message (all tick-1 in sim-time mode)
    position: np.ndarray  # (3,) sender position carried by its newest message used here
    features: np.ndarray  # (L, G): row k-1 is layer k's encoded features
    distance: float  # from the querying agent's position, metres


@dataclass(frozen=True)
class _Entry:
    tick: int
    position: np.ndarray
    features: np.ndarray


class NeighbourTable:
    """Per (sender, layer), the messages of the last `history` ticks heard. Thread-safe.

    Why more than the newest message: a fast neighbour's tick-t message can arrive while this agent is
    still planning tick t and needs that neighbour's tick t-1 message. Keeping a few ticks lets the unit
    delay hold under such races; the newest qualifying message always wins.
    """

    def __init__(self, n_layers: int = N_LAYERS, max_age_ticks: int = 1, history: int = 4) -> None:
        if n_layers < 1 or max_age_ticks < 1 or history < 1:
            raise ValueError("n_layers, max_age_ticks and history must all be >= 1")
        self.n_layers = n_layers
        self.max_age_ticks = max_age_ticks  # 1: strict unit delay (sim-time); > 1 for real-time mode
        self.history = max(history, max_age_ticks + 1)
        self._lock = threading.Lock()
        self._msgs: dict[tuple[int, int], dict[int, _Entry]] = {}  # (sender, layer) -> tick -> entry
        # "updates", "late" (older than the history kept), "removed", "inconsistent" (layer sizes differ)
        self.counts: Counter[str] = Counter()

    def update(self, sender: int, layer: int, tick: int, position: np.ndarray, features: np.ndarray) -> None:
        """Record sender's layer-`layer` (1..L) message of `tick`; a repeat of a tick replaces it."""
        if not 1 <= layer <= self.n_layers:
            raise ValueError(f"layer must be in 1..{self.n_layers}, got {layer}")
        position = np.asarray(position, dtype=np.float64).reshape(3)
        features = np.asarray(features).reshape(-1)
        with self._lock:
            by_tick = self._msgs.setdefault((sender, layer), {})
            if by_tick and len(by_tick) >= self.history and tick < min(by_tick):
                self.counts["late"] += 1  # older than everything kept: useless for any future tick
                return
            by_tick[tick] = _Entry(tick, position, features)
            while len(by_tick) > self.history:
                del by_tick[min(by_tick)]
            self.counts["updates"] += 1

    def remove(self, sender: int) -> None:
        """Forget a sender (its presence vanished)."""
        with self._lock:
            for layer in range(1, self.n_layers + 1):
                self._msgs.pop((sender, layer), None)
            self.counts["removed"] += 1

    def senders(self) -> set[int]:
        with self._lock:
            return {s for (s, _), v in self._msgs.items() if v}

    def neighbours(
        self,
        own_id: int,
        own_position: np.ndarray,
        radius: float,
        tick: int,
        max_age_ticks: int | None = None,
    ) -> dict[int, NeighbourMessages]:
        """Senders within `radius` of `own_position` with every layer's message for planning `tick`.

        A layer's message qualifies if its tick is in [tick - max_age_ticks, tick - 1]; the newest
        qualifying one is used. Senders missing any layer are left out (they are not neighbours yet).
        """
        age = self.max_age_ticks if max_age_ticks is None else max_age_ticks
        lo, hi = tick - age, tick - 1
        own = np.asarray(own_position, dtype=np.float64).reshape(3)
        with self._lock:
            senders = {s for (s, _) in self._msgs} - {own_id}
            picked: dict[int, list[_Entry]] = {}
            for s in senders:
                row: list[_Entry] = []
                for layer in range(1, self.n_layers + 1):
                    by_tick = self._msgs.get((s, layer), {})
                    ok = [t for t in by_tick if lo <= t <= hi]
                    if not ok:
                        break
                    row.append(by_tick[max(ok)])
                else:
                    picked[s] = row
        out: dict[int, NeighbourMessages] = {}
        for s, row in sorted(picked.items()):
            newest = max(row, key=lambda e: e.tick)  # ties: the lowest layer (max keeps the first)
            distance = float(np.linalg.norm(newest.position - own))
            if distance > radius:
                continue
            if len({e.features.shape for e in row}) != 1:
                # One confused sender must not stop this agent from planning: leave it out, count it.
                with self._lock:
                    self.counts["inconsistent"] += 1
                continue
            out[s] = NeighbourMessages(
                sender=s,
                ticks=tuple(e.tick for e in row),
                position=newest.position,
                features=np.stack([e.features for e in row]),
                distance=distance,
            )
        return out
