"""The paced clock of a real-time run: the world's clock runs at `pace` times wall time (the real-time
factor, as robotics simulators report it; 1 is real time), so one tick of `dt` sim seconds lasts
dt / pace wall seconds. Everything else is as in real time: the agents still plan asynchronously, a
trajectory that misses its tick is late and the drone flies its older plan.

Why: on a machine too small for the swarm the agents answer late at real time and the run measures the
machine, not the planner. A slower clock gives every plan more wall time per tick, and the run stays
faithful to what a fast enough machine would fly.

`auto` finds the pace during the run: after each window of ticks it compares the share of asked scans
answered in time with `in_time_goal` and slows down at once when the share falls short (the more, the
further short), speeds up a little after enough windows in a row with every scan answered, never beyond
real time. How many: one at first, twice as many after each slowdown (at most `max_patience`), so that
a pace just too fast is tried less and less often and the share held stays at the goal.

The slowest pace is MIN_RTF: an agent tells a dead world from a slow one by its scans (agent/node.py,
world_gone_confirm_s: none for 0.5 s), so a tick must not last much more than a quarter of that. Slower
than that, fly in sim time (lockstep), which is faithful at any speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

MIN_RTF = 0.25  # a tick of 1/15 s then lasts 0.27 s of wall time
# Where `auto` starts: half real time, then up while every scan is answered. Starting at real time, 16
# learned agents on 2 cores missed 50 of their first 80 scans before the first window slowed the clock.
AUTO_START_RTF = 0.5


@dataclass(frozen=True)
class PaceConfig:
    """rtf: the pace (MIN_RTF <= rtf <= 1), or the starting pace under `auto`. window_ticks: ticks
    per decision (5: a third of a sim second at 15 Hz, so that a clock too fast for the machine slows
    within a second of wall time). in_time_goal: the share of scans to answer in time.
    slowdown_floor: the most one window slows the clock (x0.5). speedup: the step up after windows
    with every scan answered (after `max_patience` windows at most). min_rtf: the slowest pace
    `auto` goes to."""

    rtf: float = 1.0
    auto: bool = False
    window_ticks: int = 5
    in_time_goal: float = 0.99
    slowdown_floor: float = 0.5
    speedup: float = 1.05
    max_patience: int = 8
    min_rtf: float = MIN_RTF

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rtf) and MIN_RTF <= self.rtf <= 1):
            raise ValueError(f"the real-time factor must be in [{MIN_RTF}, 1], got {self.rtf}")
        if not MIN_RTF <= self.min_rtf <= self.rtf:
            raise ValueError(f"PaceConfig.min_rtf must be in [{MIN_RTF}, rtf], got {self.min_rtf}")
        if self.window_ticks < 1:
            raise ValueError(f"PaceConfig.window_ticks must be at least 1, got {self.window_ticks}")
        if not 0 < self.in_time_goal <= 1:
            raise ValueError(f"PaceConfig.in_time_goal must be in (0, 1], got {self.in_time_goal}")

    @classmethod
    def parse(cls, text: str) -> PaceConfig:
        """`--rtf` as given: "auto" or a number in [MIN_RTF, 1]. ValueError naming the flag otherwise."""
        if text.strip().lower() == "auto":
            return cls(rtf=AUTO_START_RTF, auto=True)
        expected = f"--rtf: expected 'auto' or a number in [{MIN_RTF}, 1] (slower: --sim-time), got {text!r}"
        try:
            value = float(text)
        except ValueError:
            raise ValueError(expected) from None
        if not (math.isfinite(value) and MIN_RTF <= value <= 1):
            raise ValueError(expected)
        return cls(rtf=value)

    def label(self) -> str:
        return "auto" if self.auto else f"{self.rtf:g}"


@dataclass
class Pacer:
    """The pace now, and under `auto` its changes: `observe(asked, in_time)` after every tick."""

    config: PaceConfig
    pace: float = field(init=False)
    changes: list[dict] = field(default_factory=list)  # {"tick", "rtf", "in_time_share"} per change
    _asked: int = 0
    _in_time: int = 0
    _ticks: int = 0
    _patience: int = 1  # windows with every scan answered needed before a speed-up
    _perfect: int = 0  # such windows in a row

    def __post_init__(self) -> None:
        self.pace = self.config.rtf

    def tick_wall_s(self, dt: float) -> float:
        """How long a tick of dt sim seconds lasts on the wall clock at the current pace."""
        return dt / self.pace

    def observe(self, tick: int, asked: int, in_time: int) -> float | None:
        """Count one tick's scans: `asked` published, `in_time` of them answered before the tick was
        flown. Under `auto`, at the end of a window, returns the new pace when it changed (else None)."""
        self._asked += asked
        self._in_time += in_time
        self._ticks += 1
        if not self.config.auto or self._ticks < self.config.window_ticks or self._asked == 0:
            return None
        share = self._in_time / self._asked
        self._asked = self._in_time = self._ticks = 0
        c = self.config
        self._perfect = self._perfect + 1 if share >= 1.0 else 0
        if share < c.in_time_goal:
            # Slow down in proportion to the shortfall, at most to slowdown_floor of the pace.
            new = self.pace * max(c.slowdown_floor, share / c.in_time_goal * 0.95)
            self._patience = min(c.max_patience, 2 * self._patience)
        elif self._perfect >= self._patience:
            new = self.pace * c.speedup
            self._perfect = 0
        else:
            return None
        new = min(1.0, max(c.min_rtf, new))
        if new == self.pace:
            return None
        self.pace = new
        self.changes.append({"tick": tick, "rtf": round(new, 4), "in_time_share": round(share, 4)})
        return new
