"""Seeded network faults applied at the receiver: fixed delay, uniform jitter, Bernoulli or
Gilbert-Elliott (bursty) loss per key class, and timed partitions between sets of agents.

The kernel here has no netem, so this is how delay and loss get into a run. As in RMADER's simulated
delay, each received message of a faulted class is either dropped or queued until its delivery time
(receive time + delay + U(0, jitter)) and only then handed to its handler. The Bus (comms/bus.py) builds
one `FaultGate` per subscription that carries a faulted class; with faults off there is no gate, no
thread and no queue: handlers are called directly on the delivery thread, as before.

Reproducible: whether the n-th message on a key is dropped, and its jitter, are a hash of
(seed, receiving process name, key, n). Two runs with the same seed drop the same messages, whatever
the thread interleaving between senders, and every process draws its own pattern. Gilbert-Elliott loss
keeps one two-state chain per key, stepped by a third hashed draw per message. A partition is timed by
the tick each message claims (tick / tick_hz, in sim seconds), not by the wall clock, so in sim time it
cuts the same messages run after run.

Process faults (SIGKILL, SIGSTOP/SIGCONT, the world's death) are the launcher's (launch/swarm.py); their
specs (`KillSpec`, `StopSpec`, `KillRandomSpec`) are here, beside the network ones, so that a scenario
file's `faults:` block (`FaultPlan`, read by comms/scenario_files.py) is parsed by the same code as the flags.
"""

from __future__ import annotations

import argparse
import hashlib
import heapq
import math
import random
import re
import threading
import time
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from comms import keys
from comms.ranges import format_ranges, parse_ranges

# The key classes a fault can apply to (message kinds of comms/messages.py on agent keys).
FAULT_CLASSES = ("layer", "traj", "scan")
# What a partition cuts: the kinds an agent publishes that other agents read (layers; the expert
# reads the others' trajectories). Scans come from the world, and the world is on no side.
PARTITION_CLASSES = ("layer", "traj")

Deliver = Callable[[str, dict[str, Any]], None]


def _check_number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _check_probability(name: str, value: Any) -> float:
    value = _check_number(name, value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return value


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty loss: a two-state Markov chain per key, stepped once per message. In the good state a
    message is lost with probability `loss_good`, in the bad one with `loss_bad`; after each message
    the chain goes good -> bad with probability `p_bad` and bad -> good with `p_good` (so a stay in
    the bad state lasts 1 / p_good messages on average). Every key starts in the good state.
    `GilbertElliott.from_mean(loss, burst)` is Gilbert's special case (good delivers, bad drops)."""

    p_bad: float
    p_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_bad", "p_good", "loss_good", "loss_bad"):
            object.__setattr__(self, name, _check_probability(name, getattr(self, name)))
        if self.p_bad == 0 or self.p_good == 0:
            # A chain that never leaves a state is Bernoulli loss (or no loss): say so rather than
            # silently never entering (or never leaving) the bad state.
            raise ValueError(
                f"p_bad and p_good must be > 0 (got {self.p_bad!r}, {self.p_good!r}); for loss without"
                " bursts use loss alone"
            )

    @classmethod
    def from_mean(cls, loss: float, burst: float) -> GilbertElliott:
        """Gilbert's model with mean loss `loss` in bursts of `burst` messages on average."""
        loss, burst = _check_number("loss", loss), _check_number("burst", burst)
        if not 0.0 < loss < 1.0:
            raise ValueError(f"bursty loss needs a mean loss in (0, 1), got {loss!r}")
        if not 1.0 <= burst < math.inf:
            raise ValueError(f"the mean burst length must be >= 1 message, got {burst!r}")
        p_good = 1.0 / burst
        p_bad = loss * p_good / (1.0 - loss)  # stationary P(bad) = p_bad / (p_bad + p_good) = loss
        if p_bad > 1.0:
            raise ValueError(
                f"mean loss {loss:g} in bursts of {burst:g} messages is impossible (the good state would"
                f" have to last less than one message): use bursts of at least {loss / (1 - loss):.3g}"
            )
        return cls(p_bad, p_good, 0.0, 1.0)

    @classmethod
    def parse(cls, text: str) -> GilbertElliott:
        """'P_BAD,P_GOOD' or 'P_BAD,P_GOOD,LOSS_GOOD,LOSS_BAD' (see the class)."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) not in (2, 4):
            raise ValueError(f"expected P_BAD,P_GOOD[,LOSS_GOOD,LOSS_BAD], got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"expected numbers in P_BAD,P_GOOD[,LOSS_GOOD,LOSS_BAD], got {text!r}") from None
        return cls(*values)

    @property
    def stationary_bad(self) -> float:
        return self.p_bad / (self.p_bad + self.p_good)

    @property
    def mean_loss(self) -> float:
        pi = self.stationary_bad
        return pi * self.loss_bad + (1.0 - pi) * self.loss_good

    @property
    def mean_burst(self) -> float:
        """Mean length of a stay in the bad state, in messages."""
        return 1.0 / self.p_good

    def to_text(self) -> str:
        return f"{self.p_bad!r},{self.p_good!r},{self.loss_good!r},{self.loss_bad!r}"

    def as_dict(self) -> dict[str, float]:
        return {
            "p_bad": self.p_bad,
            "p_good": self.p_good,
            "loss_good": self.loss_good,
            "loss_bad": self.loss_bad,
            "mean_loss": self.mean_loss,
            "mean_burst": self.mean_burst,
        }


@dataclass(frozen=True)
class LinkFault:
    """What happens to each received message of one class: dropped with probability `loss`
    (Bernoulli) or by a `gilbert_elliott` chain (bursty; not both), else delivered `delay_ms` +
    U(0, `jitter_ms`) after it arrived."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    gilbert_elliott: GilbertElliott | None = None

    def __post_init__(self) -> None:
        for name in ("delay_ms", "jitter_ms", "loss"):
            object.__setattr__(self, name, _check_number(name, getattr(self, name)))
        if self.delay_ms < 0 or self.delay_ms == float("inf"):
            raise ValueError(f"delay_ms must be finite and >= 0, got {self.delay_ms!r}")
        if self.jitter_ms < 0 or self.jitter_ms == float("inf"):
            raise ValueError(f"jitter_ms must be finite and >= 0, got {self.jitter_ms!r}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss!r}")
        ge = self.gilbert_elliott
        if ge is not None and not isinstance(ge, GilbertElliott):
            raise ValueError(f"gilbert_elliott must be a GilbertElliott, got {ge!r}")
        if ge is not None and self.loss > 0:
            raise ValueError("give either loss (Bernoulli) or gilbert_elliott (bursty loss), not both")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.gilbert_elliott is not None or self.delays

    @property
    def delays(self) -> bool:
        return self.delay_ms > 0 or self.jitter_ms > 0

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"delay_ms": self.delay_ms, "jitter_ms": self.jitter_ms, "loss": self.loss}
        if self.gilbert_elliott is not None:
            out["gilbert_elliott"] = self.gilbert_elliott.as_dict()
        return out

    def describe(self) -> str:
        text = f"delay {self.delay_ms:g} ms + U(0, {self.jitter_ms:g}) ms, "
        ge = self.gilbert_elliott
        if ge is None:
            return text + f"loss {self.loss:g}"
        return text + (
            f"bursty loss (Gilbert-Elliott p_bad {ge.p_bad:.3g}, p_good {ge.p_good:.3g}, loss"
            f" {ge.loss_good:g}/{ge.loss_bad:g}: mean {ge.mean_loss:.3g} in bursts of {ge.mean_burst:.3g})"
        )


# The fault of a class that only a partition touches: checked for the cut, then passed untouched.
_NO_LINK_FAULT = LinkFault()

_GROUP_SEPARATORS = re.compile(r"[|/]")


@dataclass(frozen=True)
class Partition:
    """From sim time `start_s` for `duration_s`, agents on different sides hear nothing of each other.
    The sides are `groups` plus one more: every agent listed in no group (so a single group is cut off
    from the rest of the swarm). Written `GROUPS@START:DURATION`, the groups separated by `/` or `|`,
    each a comma list of ids and ranges: `0-3/4-7@5:10`, `0,2/1,3@2:1`, `5@0:30` (5 alone)."""

    groups: tuple[frozenset[int], ...]
    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        groups = tuple(frozenset(g) for g in self.groups)
        if not groups or any(not g for g in groups):
            raise ValueError("a partition needs at least one non-empty group of agents")
        seen: set[int] = set()
        for g in groups:
            if any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in g):
                raise ValueError(f"agent ids must be non-negative ints, got {sorted(g, key=str)}")
            twice = seen & g
            if twice:
                raise ValueError(f"agents {format_ranges(twice)} are in two groups of one partition")
            seen |= g
        object.__setattr__(self, "groups", tuple(sorted(groups, key=min)))
        for name in ("start_s", "duration_s"):
            object.__setattr__(self, name, _check_number(name, getattr(self, name)))
        if not 0.0 <= self.start_s < math.inf:
            raise ValueError(f"a partition's start must be finite sim seconds >= 0, got {self.start_s!r}")
        if not 0.0 < self.duration_s < math.inf:
            raise ValueError(f"a partition's duration must be finite seconds > 0, got {self.duration_s!r}")

    @classmethod
    def parse(cls, text: str) -> Partition:
        text = str(text).strip()
        groups_text, at, window = text.partition("@")
        start, colon, duration = window.partition(":")
        if not at or not colon or not groups_text.strip():
            raise ValueError(
                f"a partition is GROUPS@START:DURATION (e.g. 0-3/4-7@5:10: agents 0-3 and 4-7 hear nothing"
                f" of each other from 5 s for 10 s), got {text!r}"
            )
        try:
            start_s, duration_s = float(start), float(duration)
        except ValueError:
            raise ValueError(f"partition {text!r}: START and DURATION must be seconds") from None
        sides = _GROUP_SEPARATORS.split(groups_text)
        groups = tuple(frozenset(parse_ranges(g, f"partition {text!r}")) for g in sides)
        return cls(groups, start_s, duration_s)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def agents(self) -> frozenset[int]:
        return frozenset().union(*self.groups)

    def side(self, agent: int) -> int:
        for k, g in enumerate(self.groups):
            if agent in g:
                return k
        return len(self.groups)  # the rest of the swarm

    def separates(self, a: int, b: int) -> bool:
        return self.side(a) != self.side(b)

    def covers(self, t: float) -> bool:
        """Whether sim time t is inside the window [start, start + duration)."""
        eps = 1e-9  # tick / rate lands on the bounds in floating point: 75 / 15 is 5.0 (or a hair off)
        return self.start_s - eps <= t < self.end_s - eps

    def to_text(self) -> str:
        return "/".join(format_ranges(g) for g in self.groups) + f"@{self.start_s!r}:{self.duration_s!r}"

    def describe(self) -> str:
        sides = " | ".join(format_ranges(g) for g in self.groups)
        return f"partition {sides} | the rest, from {self.start_s:g} s for {self.duration_s:g} s"

    def as_dict(self) -> dict[str, Any]:
        return {
            "groups": [sorted(g) for g in self.groups],
            "start_s": self.start_s,
            "duration_s": self.duration_s,
        }


@dataclass(frozen=True)
class FaultConfig:
    """The faults of one process's subscriptions: a `LinkFault` per key class, timed `partitions`
    between agents (which need `tick_hz`, the world's tick rate, to read a message's tick as sim time),
    and the run's seed.

    `FaultConfig()` is off. `FaultConfig.uniform(delay_ms=50, loss=0.1)` puts the same fault on every
    class of `classes` (default all of FAULT_CLASSES).
    """

    per_class: Mapping[str, LinkFault] = field(default_factory=dict)
    seed: int = 0
    partitions: tuple[Partition, ...] = ()
    tick_hz: float | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.per_class) - set(FAULT_CLASSES))
        if unknown:
            raise ValueError(f"fault classes must be among {FAULT_CLASSES}, got {unknown}")
        for cls, fault in self.per_class.items():
            if not isinstance(fault, LinkFault):
                raise ValueError(f"per_class[{cls!r}] must be a LinkFault, got {fault!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an int, got {self.seed!r}")
        # Only the active classes are kept, in a fixed order: equal configs compare equal.
        active = {
            c: self.per_class[c] for c in FAULT_CLASSES if c in self.per_class and self.per_class[c].active
        }
        object.__setattr__(self, "per_class", active)
        partitions = tuple(self.partitions)
        for p in partitions:
            if not isinstance(p, Partition):
                raise ValueError(f"partitions must be Partition objects, got {p!r}")
        object.__setattr__(self, "partitions", partitions)
        if not partitions:
            object.__setattr__(self, "tick_hz", None)  # unused without partitions: off configs compare equal
        elif self.tick_hz is None:
            raise ValueError(
                "partitions are timed by each message's tick: tick_hz (the world's tick rate, the"
                " scenario's sensing rate_hz) is needed"
            )
        else:
            hz = _check_number("tick_hz", self.tick_hz)
            if not 0 < hz < math.inf:
                raise ValueError(f"tick_hz must be a positive rate, got {self.tick_hz!r}")
            object.__setattr__(self, "tick_hz", hz)

    @classmethod
    def uniform(
        cls,
        delay_ms: float = 0.0,
        jitter_ms: float = 0.0,
        loss: float = 0.0,
        classes: Iterable[str] = FAULT_CLASSES,
        seed: int = 0,
        gilbert_elliott: GilbertElliott | None = None,
        partitions: Iterable[Partition] = (),
        tick_hz: float | None = None,
    ) -> FaultConfig:
        fault = LinkFault(delay_ms, jitter_ms, loss, gilbert_elliott)
        return cls({c: fault for c in parse_classes(classes)}, seed, tuple(partitions), tick_hz)

    @property
    def active(self) -> bool:
        return bool(self.per_class) or bool(self.partitions)

    def for_kind(self, kind: str | None) -> LinkFault | None:
        """The fault on messages of `kind`, None when they pass untouched (a class only a partition
        can cut gets a fault that does nothing else, so that the Bus gives it a gate)."""
        if kind is None:
            return None
        fault = self.per_class.get(kind)
        if fault is None and self.partitions and kind in PARTITION_CLASSES:
            return _NO_LINK_FAULT
        return fault

    def cuts(self, receiver: int | None, kind: str, key: str, msg: Mapping[str, Any]) -> Partition | None:
        """The partition that keeps this message of an agent's key from agent `receiver`, if any."""
        if receiver is None or not self.partitions or kind not in PARTITION_CLASSES:
            return None
        try:
            sender = keys.parse_agent_id(key)
            t = int(msg["tick"]) / self.tick_hz  # type: ignore[operator]
        except (keys.KeyFormatError, KeyError, TypeError, ValueError):
            return None
        for p in self.partitions:
            if p.covers(t) and p.separates(sender, receiver):
                return p
        return None

    def as_dict(self) -> dict[str, Any]:
        """What result.json records (`measurements.faults`)."""
        out: dict[str, Any] = {
            "seed": self.seed,
            "applied_at": "receiver",
            "classes": {c: f.as_dict() for c, f in self.per_class.items()},
            "partitions": [p.as_dict() for p in self.partitions],
        }
        if self.partitions:
            out["tick_hz"] = self.tick_hz
        return out

    def describe(self) -> str:
        if not self.active:
            return "none"
        groups: dict[LinkFault, list[str]] = {}
        for c, f in self.per_class.items():
            groups.setdefault(f, []).append(c)
        parts = [f"{'/'.join(cs)}: {f.describe()}" for f, cs in groups.items()]
        parts += [p.describe() for p in self.partitions]
        return "; ".join(parts) + f" (seed {self.seed}, at the receiver)"

    def to_argv(self) -> list[str]:
        """The flags of `add_fault_args` that rebuild this config (a launcher's children); one fault for
        all its classes only, as on the command line."""
        if not self.active:
            return []
        argv: list[str] = []
        faults = set(self.per_class.values())
        if len(faults) > 1:
            raise ValueError("to_argv needs one LinkFault for all faulted classes (the flags hold one)")
        if faults:
            (f,) = faults
            argv += ["--delay-ms", repr(f.delay_ms), "--jitter-ms", repr(f.jitter_ms), "--loss", repr(f.loss)]
            if f.gilbert_elliott is not None:
                argv += ["--gilbert-elliott", f.gilbert_elliott.to_text()]
            argv += ["--fault-keys", ",".join(self.per_class)]
        for p in self.partitions:
            argv.append(f"--partition={p.to_text()}")
        if self.partitions:
            argv += ["--fault-tick-hz", repr(self.tick_hz)]
        return argv + ["--fault-seed", str(self.seed)]


def parse_classes(classes: Iterable[str] | str) -> tuple[str, ...]:
    """'layer,traj' or an iterable of class names -> a tuple in FAULT_CLASSES order; ValueError else."""
    items = classes.split(",") if isinstance(classes, str) else list(classes)
    names = {c.strip() for c in items if c.strip()}
    unknown = sorted(names - set(FAULT_CLASSES))
    if unknown:
        raise ValueError(
            f"fault key classes must be among {', '.join(FAULT_CLASSES)}; got {', '.join(unknown)}"
        )
    return tuple(c for c in FAULT_CLASSES if c in names)


def add_fault_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The fault flags (comms/faults.py); read back with `faults_from_args`."""
    g = parser.add_argument_group("faults (applied at each receiver; comms/faults.py)")
    g.add_argument(
        "--delay-ms", type=_milliseconds, default=0.0, help="fixed delay added to each message (ms)"
    )
    g.add_argument(
        "--jitter-ms", type=_milliseconds, default=0.0, help="plus a uniform delay in [0, JITTER] ms"
    )
    g.add_argument(
        "--loss", type=_probability, default=0.0, help="probability that a message is dropped, in [0, 1]"
    )
    g.add_argument(
        "--loss-burst",
        type=_burst,
        default=None,
        metavar="MESSAGES",
        help="with --loss: drop in bursts of this many messages on average (Gilbert's model: a good state"
        " that delivers, a bad one that drops, per key), at the same mean loss",
    )
    g.add_argument(
        "--gilbert-elliott",
        type=_gilbert_elliott,
        default=None,
        metavar="P_BAD,P_GOOD[,LOSS_GOOD,LOSS_BAD]",
        help="bursty loss, the general Gilbert-Elliott chain per key: P(good->bad) and P(bad->good) per"
        " message, and the loss in each state (default 0 and 1); instead of --loss",
    )
    g.add_argument(
        "--fault-keys",
        type=_classes,
        default=",".join(FAULT_CLASSES),
        metavar="CLASSES",
        help="the key classes the faults apply to, comma separated (default %(default)s)",
    )
    g.add_argument(
        "--partition",
        type=_partition,
        action="append",
        default=[],
        metavar="GROUPS@START:DURATION",
        help="from sim time START for DURATION seconds, agents of different groups hear nothing of each"
        " other (layers, trajectories); groups separated by / (or |, quoted), each ids and ranges, agents"
        " in no group one more side: 0-3/4-7@5:10, 2@1:3 (repeatable)",
    )
    g.add_argument(
        "--fault-tick-hz",
        type=_rate,
        default=None,
        metavar="HZ",
        help="the world's tick rate, to time --partition by each message's tick (launch/swarm.py passes"
        " the scenario's)",
    )
    g.add_argument(
        "--fault-seed",
        type=int,
        default=None,
        help="seed of the drop and jitter draws (default: the run's seed, else 0)",
    )
    return parser


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _milliseconds(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"a delay must be >= 0 ms, got {text!r}")
    return value


def _probability(text: str) -> float:
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"a loss probability must be in [0, 1], got {text!r}")
    return value


def _classes(text: str) -> str:
    try:
        parse_classes(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def _burst(text: str) -> float:
    value = _number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"a mean burst is at least 1 message, got {text!r}")
    return value


def _rate(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"a tick rate must be > 0 Hz, got {text!r}")
    return value


def _gilbert_elliott(text: str) -> GilbertElliott:
    try:
        return GilbertElliott.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--gilbert-elliott: {err}") from None


def _partition(text: str) -> Partition:
    try:
        return Partition.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def faults_from_args(
    ns: argparse.Namespace, default_seed: int = 0, default_tick_hz: float | None = None
) -> FaultConfig:
    """The FaultConfig of a parser that went through `add_fault_args` (off if it did not);
    `default_seed` and `default_tick_hz` stand where --fault-seed and --fault-tick-hz were not given.
    Raises ValueError for flags that do not go together (e.g. --loss-burst without --loss)."""
    if not hasattr(ns, "loss"):
        return FaultConfig()
    seed = default_seed if ns.fault_seed is None else ns.fault_seed
    loss = ns.loss
    ge: GilbertElliott | None = getattr(ns, "gilbert_elliott", None)
    burst = getattr(ns, "loss_burst", None)
    if ge is not None and (loss > 0 or burst is not None):
        raise ValueError(
            "--gilbert-elliott is a loss model of its own: give it without --loss and --loss-burst"
        )
    if burst is not None:
        if not loss > 0:
            raise ValueError("--loss-burst needs --loss (the mean loss of the bursty model)")
        ge, loss = GilbertElliott.from_mean(loss, burst), 0.0
    tick_hz = getattr(ns, "fault_tick_hz", None)
    return FaultConfig.uniform(
        ns.delay_ms,
        ns.jitter_ms,
        loss,
        parse_classes(ns.fault_keys),
        seed,
        gilbert_elliott=ge,
        partitions=getattr(ns, "partition", None) or (),
        tick_hz=default_tick_hz if tick_hz is None else tick_hz,
    )


# --- process faults (the launcher injects them: launch/swarm.py) ----------------------------------


class FaultSpecError(argparse.ArgumentTypeError, ValueError):
    """A fault written wrong. argparse prints it as a usage error after the flag's name; elsewhere (a
    scenario's `faults:` block) it is a ValueError like the network faults' own."""


# --kill-random's default window of sim times: most drones of the shipped scenarios are still flying.
KILL_RANDOM_WINDOW_S = (1.0, 5.0)


def sim_seconds(text: str) -> float:
    """A sim time in seconds, >= 0 and finite (--kill-world, faults.kill_world)."""
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"expected sim seconds, got {text!r}") from None
    if not 0 <= value < math.inf:
        raise FaultSpecError(f"expected sim seconds >= 0, got {text!r}")
    return value


@dataclass(frozen=True)
class KillSpec:
    """SIGKILL `agent` at sim time `at_s`. Written ID@SECONDS."""

    agent: int
    at_s: float  # sim time

    @classmethod
    def parse(cls, text: str) -> KillSpec:
        try:
            agent, at = str(text).split("@")
            spec = cls(int(agent), float(at))
        except ValueError:
            raise FaultSpecError(f"expected ID@SECONDS (e.g. 2@3.0), got {text!r}") from None
        if spec.agent < 0 or not 0 <= spec.at_s < math.inf:
            raise FaultSpecError(f"a kill needs a non-negative id and time, got {text!r}")
        return spec

    def to_text(self) -> str:
        return f"{self.agent}@{self.at_s!r}"


@dataclass(frozen=True)
class StopSpec:
    """SIGSTOP `agent` at sim time `at_s`, SIGCONT it `duration_s` wall seconds later (a hung process
    is a wall-clock fault: in sim time the world may wait for it, and sim time then stands still).
    Written ID@SECONDS:DURATION."""

    agent: int
    at_s: float
    duration_s: float

    @classmethod
    def parse(cls, text: str) -> StopSpec:
        try:
            agent, window = str(text).split("@")
            at, duration = window.split(":")
            spec = cls(int(agent), float(at), float(duration))
        except ValueError:
            raise FaultSpecError(
                f"expected ID@SECONDS:DURATION (e.g. 2@3.0:3: SIGSTOP agent 2 at sim time 3 s, SIGCONT it"
                f" 3 s later), got {text!r}"
            ) from None
        if spec.agent < 0 or not 0 <= spec.at_s < math.inf or not 0 < spec.duration_s < math.inf:
            raise FaultSpecError(
                f"a stop needs a non-negative id and time and a positive duration, got {text!r}"
            )
        return spec

    def to_text(self) -> str:
        return f"{self.agent}@{self.at_s!r}:{self.duration_s!r}"


@dataclass(frozen=True)
class KillRandomSpec:
    """SIGKILL round(fraction * n) agents, drawn with the fault seed, each at a time drawn uniformly in
    [from_s, to_s] sim seconds. Written FRACTION or FRACTION@FROM:TO."""

    fraction: float
    from_s: float = KILL_RANDOM_WINDOW_S[0]
    to_s: float = KILL_RANDOM_WINDOW_S[1]

    @classmethod
    def parse(cls, text: str) -> KillRandomSpec:
        fraction, at, window = str(text).partition("@")
        try:
            if at:
                lo, hi = window.split(":")
                spec = cls(float(fraction), float(lo), float(hi))
            else:
                spec = cls(float(fraction))
        except ValueError:
            raise FaultSpecError(
                f"expected FRACTION or FRACTION@FROM:TO (e.g. 0.25@1:4: a quarter of the agents, each at a"
                f" sim time in [1, 4] s), got {text!r}"
            ) from None
        if not 0 < spec.fraction <= 1:
            raise FaultSpecError(f"FRACTION must be in (0, 1], got {text!r}")
        if not 0 <= spec.from_s <= spec.to_s < math.inf:
            raise FaultSpecError(f"the window FROM:TO must be sim seconds with 0 <= FROM <= TO, got {text!r}")
        return spec

    def draw(self, n: int, seed: int) -> list[KillSpec]:
        """The kills, the same for the same (n, seed): agents in id order."""
        count = math.floor(self.fraction * n + 0.5)
        if count < 1:
            raise ValueError(f"{self.fraction:g} of {n} agents kills no agent")
        rng = random.Random(f"kill-random|{seed}")  # a str seed: the same on every platform and run
        agents = sorted(rng.sample(range(n), count))
        return [KillSpec(a, round(rng.uniform(self.from_s, self.to_s), 3)) for a in agents]

    def to_text(self) -> str:
        return f"{self.fraction!r}@{self.from_s!r}:{self.to_s!r}"


# --- a run's faults written down: a scenario's `faults:` block, or the flags ----------------------

# Each key of a scenario's `faults:` block, with the argparse dest and the flag of launch/swarm.py it
# stands for: one vocabulary, so that an experiment run from flags can be written down as it was.
FAULT_FILE_KEYS: dict[str, tuple[str, str]] = {
    "delay_ms": ("delay_ms", "--delay-ms"),
    "jitter_ms": ("jitter_ms", "--jitter-ms"),
    "loss": ("loss", "--loss"),
    "loss_burst": ("loss_burst", "--loss-burst"),
    "gilbert_elliott": ("gilbert_elliott", "--gilbert-elliott"),
    "keys": ("fault_keys", "--fault-keys"),
    "seed": ("fault_seed", "--fault-seed"),
    "partitions": ("partition", "--partition"),
    "kill": ("kill", "--kill"),
    "stop": ("stop", "--stop"),
    "kill_world": ("kill_world", "--kill-world"),
    "kill_random": ("kill_random", "--kill-random"),
}
# One fault, the loss model: a flag of these replaces the file's three together (mixing a file's
# Gilbert-Elliott chain with a flag's Bernoulli loss would be no model at all).
LOSS_MODEL_KEYS = ("loss", "loss_burst", "gilbert_elliott")
# Lists of faults: the flags' entries are added to the file's.
FAULT_LIST_KEYS = ("partitions", "kill", "stop")
ORIGIN_SCENARIO, ORIGIN_FLAG = "scenario", "flag"  # where a fault came from (result.json `origin`)


class FaultFieldError(ValueError):
    """A bad key of a `faults:` block: `key` (e.g. 'kill[1]') and what is wrong with it (`detail`)."""

    def __init__(self, key: str, detail: str) -> None:
        super().__init__(f"{key}: {detail}")
        self.key = key
        self.detail = detail


def _file_value(key: str, parse: Callable[[], Any]) -> Any:
    """parse() with its error named by the block's key (the flags' parsers raise argparse's errors)."""
    try:
        return parse()
    except (ValueError, OverflowError, argparse.ArgumentTypeError) as err:
        raise FaultFieldError(key, str(err)) from None


def _file_number(key: str, raw: Any, flag_type: Callable[[str], float]) -> float:
    """A number of the block, checked by the flag's own type function (the same bounds and messages)."""
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise FaultFieldError(key, f"expected a number, got {type(raw).__name__} {raw!r}")
    return _file_value(key, lambda: flag_type(repr(float(raw))))


def _file_texts(key: str, raw: Any, what: str) -> list[str]:
    if not isinstance(raw, (list, tuple)):
        raise FaultFieldError(key, f"expected a list of {what} strings, got {type(raw).__name__} {raw!r}")
    for k, item in enumerate(raw):
        if not isinstance(item, str):
            raise FaultFieldError(
                f"{key}[{k}]", f"expected a string {what}, got {type(item).__name__} {item!r}"
            )
    return list(raw)


def _file_keys(raw: Any) -> tuple[str, ...]:
    """faults.keys: what --fault-keys takes (a comma list), or a YAML list of class names."""
    if isinstance(raw, str):
        items = raw.split(",")
    elif isinstance(raw, (list, tuple)) and all(isinstance(c, str) for c in raw):
        items = list(raw)
    else:
        raise FaultFieldError(
            "keys", f"expected a list of key classes ({', '.join(FAULT_CLASSES)}), got {raw!r}"
        )
    classes = _file_value("keys", lambda: parse_classes(items))
    if not classes:
        raise FaultFieldError("keys", f"expected at least one of {', '.join(FAULT_CLASSES)}")
    return classes


@dataclass(frozen=True)
class FaultPlan:
    """A run's faults as written down, in the flags' vocabulary (FAULT_FILE_KEYS): a scenario file's
    `faults:` block (`from_mapping`) or the flags given on a command line (`from_args`). None, or an
    empty tuple, is 'not given': the launcher merges a file's plan with the flags' (`merge_fault_plans`)
    and builds the network part (`network_config`); the process faults are its own to inject."""

    delay_ms: float | None = None
    jitter_ms: float | None = None
    loss: float | None = None
    loss_burst: float | None = None
    gilbert_elliott: GilbertElliott | None = None
    keys: tuple[str, ...] | None = None
    seed: int | None = None
    partitions: tuple[Partition, ...] = ()
    kill: tuple[KillSpec, ...] = ()
    stop: tuple[StopSpec, ...] = ()
    kill_world: float | None = None
    kill_random: KillRandomSpec | None = None

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> FaultPlan:
        """A `faults:` block (plain data, as YAML gives it) checked by the flags' parsers and the
        network faults' own validation; FaultFieldError names the bad key."""
        if not isinstance(data, Mapping):
            raise FaultFieldError("", f"expected a mapping of faults, got {type(data).__name__} {data!r}")
        unknown = sorted(str(k) for k in data if k not in FAULT_FILE_KEYS)
        if unknown:
            raise FaultFieldError(
                unknown[0], f"unknown key; expected one of: {', '.join(sorted(FAULT_FILE_KEYS))}"
            )
        values: dict[str, Any] = {}
        for key, raw in data.items():
            if key in ("delay_ms", "jitter_ms"):
                values[key] = _file_number(key, raw, _milliseconds)
            elif key == "loss":
                values[key] = _file_number(key, raw, _probability)
            elif key == "loss_burst":
                values[key] = _file_number(key, raw, _burst)
            elif key == "kill_world":
                values[key] = _file_number(key, raw, sim_seconds)
            elif key == "gilbert_elliott":
                if not isinstance(raw, str):
                    raise FaultFieldError(key, f"expected 'P_BAD,P_GOOD[,LOSS_GOOD,LOSS_BAD]', got {raw!r}")
                values[key] = _file_value(key, lambda raw=raw: GilbertElliott.parse(raw))
            elif key == "keys":
                values[key] = _file_keys(raw)
            elif key == "seed":
                if isinstance(raw, bool) or not isinstance(raw, int):
                    raise FaultFieldError(key, f"expected an integer, got {type(raw).__name__} {raw!r}")
                values[key] = raw
            elif key == "kill_random":
                if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
                    raise FaultFieldError(key, f"expected FRACTION or 'FRACTION@FROM:TO', got {raw!r}")
                values[key] = _file_value(key, lambda raw=raw: KillRandomSpec.parse(str(raw)))
            else:  # the lists, one text per fault as its flag takes it
                what, parse = {
                    "partitions": ("GROUPS@START:DURATION", Partition.parse),
                    "kill": ("ID@SECONDS", KillSpec.parse),
                    "stop": ("ID@SECONDS:DURATION", StopSpec.parse),
                }[key]
                texts = _file_texts(key, raw, what)
                values[key] = tuple(
                    _file_value(f"{key}[{k}]", lambda t=t, parse=parse: parse(t)) for k, t in enumerate(texts)
                )
        plan = cls(**values)
        plan.loss_model()  # loss, loss_burst and gilbert_elliott must make one model
        return plan

    @classmethod
    def from_args(cls, ns: argparse.Namespace, given: Collection[str]) -> FaultPlan:
        """The faults of a command line: of the FAULT_FILE_KEYS flags, those whose dest is in `given`
        (set on the command line, not left at their defaults)."""
        values: dict[str, Any] = {}
        for key, (dest, _flag) in FAULT_FILE_KEYS.items():
            if dest not in given or getattr(ns, dest, None) is None:
                continue
            value = getattr(ns, dest)
            if key == "keys":
                value = parse_classes(value)
            elif key in FAULT_LIST_KEYS:
                value = tuple(value)
            values[key] = value
        return cls(**values)

    @property
    def empty(self) -> bool:
        return not self.items()

    def loss_model(self) -> tuple[float, GilbertElliott | None]:
        """(Bernoulli loss, Gilbert-Elliott chain) of loss, loss_burst and gilbert_elliott, as the flags
        combine them (faults_from_args); FaultFieldError naming the key that does not fit."""
        loss, ge = self.loss or 0.0, self.gilbert_elliott
        if ge is not None and (loss > 0 or self.loss_burst is not None):
            raise FaultFieldError(
                "gilbert_elliott", "a loss model of its own: give it without loss and loss_burst"
            )
        if self.loss_burst is not None:
            if not loss > 0:
                raise FaultFieldError("loss_burst", "needs loss (the mean loss of the bursty model)")
            ge = _file_value("loss_burst", lambda: GilbertElliott.from_mean(loss, self.loss_burst))
            loss = 0.0
        return loss, ge

    def network_config(self, default_seed: int = 0, tick_hz: float | None = None) -> FaultConfig:
        """The FaultConfig of the network part (what every receiving process applies); the seed defaults
        to `default_seed` (the run's), partitions are timed at `tick_hz` (the scenario's sensing rate)."""
        loss, ge = self.loss_model()
        return FaultConfig.uniform(
            self.delay_ms or 0.0,
            self.jitter_ms or 0.0,
            loss,
            FAULT_CLASSES if self.keys is None else self.keys,
            default_seed if self.seed is None else self.seed,
            gilbert_elliott=ge,
            partitions=self.partitions,
            tick_hz=tick_hz,
        )

    def items(self) -> list[tuple[str, str]]:
        """(key, text) of every fault given, in FAULT_FILE_KEYS order; one per entry of a list."""
        out: list[tuple[str, str]] = []
        for key, value in self.to_dict().items():
            if key in FAULT_LIST_KEYS:
                out += [(key, text) for text in value]
            elif key == "keys":
                out.append((key, ",".join(value)))
            else:
                out.append((key, f"{value:g}" if isinstance(value, float) else str(value)))
        return out

    def to_dict(self) -> dict[str, Any]:
        """The `faults:` block (plain data) that `from_mapping` reads back into an equal plan."""
        out: dict[str, Any] = {}
        for key in FAULT_FILE_KEYS:
            value = getattr(self, key)
            if value is None or value == ():
                continue
            if key in FAULT_LIST_KEYS:
                out[key] = [v.to_text() for v in value]
            elif key == "keys":
                out[key] = list(value)
            elif isinstance(value, (GilbertElliott, KillRandomSpec)):
                out[key] = value.to_text()
            else:
                out[key] = value
        return out


def merge_fault_plans(file: FaultPlan, flags: FaultPlan) -> tuple[FaultPlan, dict[str, str]]:
    """The run's plan from a scenario's block and the command line's flags, and where each setting of
    it came from (key -> ORIGIN_SCENARIO or ORIGIN_FLAG; the lists' entries: the file's first). The
    rule: a flag replaces the file's value of its setting (--loss, --loss-burst and --gilbert-elliott
    the file's whole loss model); --partition, --kill and --stop add to the file's lists."""
    values: dict[str, Any] = {}
    origins: dict[str, str] = {}
    flags_loss = any(getattr(flags, k) is not None for k in LOSS_MODEL_KEYS)
    for key in FAULT_FILE_KEYS:
        mine, theirs = getattr(file, key), getattr(flags, key)
        if key in FAULT_LIST_KEYS:
            values[key] = mine + theirs
            continue
        use_flag = flags_loss if key in LOSS_MODEL_KEYS else theirs is not None
        values[key] = theirs if use_flag else mine
        if values[key] is not None:
            origins[key] = ORIGIN_FLAG if use_flag else ORIGIN_SCENARIO
    return FaultPlan(**values), origins


def _draws(seed: int, receiver: str, key: str, n: int) -> tuple[float, float]:
    """Two uniforms in [0, 1) for the n-th message on `key` at `receiver`: (loss draw, jitter draw)."""
    digest = hashlib.blake2b(f"{seed}|{receiver}|{key}|{n}".encode(), digest_size=16).digest()
    return (
        int.from_bytes(digest[:8], "little") / 2.0**64,
        int.from_bytes(digest[8:], "little") / 2.0**64,
    )


def _state_draw(seed: int, receiver: str, key: str, n: int) -> float:
    """The uniform that steps a Gilbert-Elliott chain after the n-th message (its own hash, so that
    Bernoulli runs keep their drop patterns)."""
    digest = hashlib.blake2b(f"{seed}|{receiver}|{key}|{n}|ge".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") / 2.0**64


_AGENT_RECEIVER = re.compile(r"agent-(0|[1-9][0-9]*)")


def receiver_agent(receiver: str) -> int | None:
    """The agent id of a receiving process named as agents name their Bus ('agent-3' -> 3), else None
    (the world, monitors: on no side of a partition)."""
    m = _AGENT_RECEIVER.fullmatch(receiver)
    return None if m is None else int(m.group(1))


class FaultGate:
    """The faults of one subscription. `offer(kind, key, msg)` runs on the subscription's delivery
    thread: it returns False for a dropped message (lost, or cut by a partition), calls `deliver` at
    once for an untouched one, and queues a delayed one for the gate's own timer thread (started on the
    first delayed message), which delivers in time order, keeping each key's order (an ordered
    transport, as Zenoh over TCP)."""

    def __init__(self, config: FaultConfig, receiver: str, deliver: Deliver, name: str = "faults") -> None:
        self.config, self.receiver, self._deliver, self._name = config, receiver, deliver, name
        self._receiver_agent = receiver_agent(receiver)
        self._seen: dict[str, int] = {}  # messages offered per key (the n of the draws)
        self._bad: dict[str, bool] = {}  # Gilbert-Elliott: whether each key's chain is in the bad state
        self._last_due: dict[str, float] = {}  # each key's latest delivery time: keeps its order
        self._heap: list[tuple[float, int, str, dict[str, Any]]] = []
        self._order = 0
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.dropped = 0  # lost and cut together (the Bus's fault_dropped)
        self.partitioned = 0  # of which cut by a partition
        self.delayed = 0

    def offer(self, kind: str, key: str, msg: dict[str, Any]) -> bool:
        fault = self.config.for_kind(kind)
        if fault is None:
            self._deliver(key, msg)
            return True
        if self.config.partitions and self.config.cuts(self._receiver_agent, kind, key, msg) is not None:
            self.dropped += 1
            self.partitioned += 1
            return False
        if not fault.active:
            self._deliver(key, msg)
            return True
        n = self._seen.get(key, 0)
        self._seen[key] = n + 1
        u_loss, u_jitter = _draws(self.config.seed, self.receiver, key, n)
        ge = fault.gilbert_elliott
        if ge is None:
            lost = u_loss < fault.loss
        else:
            bad = self._bad.get(key, False)
            lost = u_loss < (ge.loss_bad if bad else ge.loss_good)
            u_state = _state_draw(self.config.seed, self.receiver, key, n)
            self._bad[key] = u_state >= ge.p_good if bad else u_state < ge.p_bad
        if lost:
            self.dropped += 1
            return False
        if not fault.delays:
            self._deliver(key, msg)
            return True
        due = time.monotonic() + (fault.delay_ms + u_jitter * fault.jitter_ms) / 1000.0
        due = max(due, self._last_due.get(key, due))
        self._last_due[key] = due
        with self._cond:
            if self._closed:
                return False
            heapq.heappush(self._heap, (due, self._order, key, msg))
            self._order += 1
            self.delayed += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
                self._thread.start()
            self._cond.notify()
        return True

    def pending(self) -> int:
        with self._cond:
            return len(self._heap)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed:
                    if self._heap:
                        wait = self._heap[0][0] - time.monotonic()
                        if wait <= 0:
                            break
                        self._cond.wait(wait)
                    else:
                        self._cond.wait()
                if self._closed:
                    return
                _, _, key, msg = heapq.heappop(self._heap)
            self._deliver(key, msg)  # outside the lock: a slow handler delays only later messages

    def close(self) -> None:
        """Stop the timer thread; messages still queued are never delivered (they were in flight)."""
        with self._cond:
            self._closed = True
            self._heap.clear()
            self._cond.notify_all()
