"""Every Zenoh key expression of the swarm, in one place (the wire contract: docs/architecture.md).

Agents own `swarm/<id>/...` (id a non-negative int written in decimal), the world owns `swarm/world/...`,
the launcher `swarm/launch/...`.
Node adapters build keys only through these functions, and parse incoming keys with `parse_*`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

PREFIX = "swarm"
WORLD = "world"  # the world's chunk: never an agent id
N_LAYERS = 5  # L in the paper: GNN layers that each send one message per tick

WORLD_CLOCK = f"{PREFIX}/{WORLD}/clock"
WORLD_POSES = f"{PREFIX}/{WORLD}/poses"
WORLD_EVENTS = f"{PREFIX}/{WORLD}/events"
WORLD_RESULT = f"{PREFIX}/{WORLD}/result"
# Privileged ground truth (exact obstacle shapes and motion): for the expert planner only.
WORLD_OBSTACLES = f"{PREFIX}/{WORLD}/obstacles"
WORLD_PRESENCE = f"{PREFIX}/{WORLD}/alive"
# The 3D view (launch/viz.py, on a monitor's credentials) holds this token once it has subscribed to the
# run's keys; `swarm.py --viz` waits for it before the world starts. `viewer` is no agent id either.
VIEWER_PRESENCE = f"{PREFIX}/viewer/alive"
# The live Foxglove server (launch/foxglove_live.py, on a monitor's credentials) holds this one once it has
# subscribed; `swarm.py --foxglove` waits for it before the world starts. `foxglove` is no agent id.
FOXGLOVE_PRESENCE = f"{PREFIX}/foxglove/alive"

LAUNCH = "launch"  # the launcher's chunk (fault injection), never an agent id either
# Launcher -> world: an "event" (kind "killed") sent just before a fault injector kills an agent, so the
# world records a kill rather than a loss when the agent's presence then vanishes.
LAUNCH_KILLS = f"{PREFIX}/{LAUNCH}/kills"
# Launcher -> the remote hosts' launchers (launch/host.py): a "stop" notice, so that the host running that
# agent SIGSTOPs it and SIGCONTs it `duration_s` wall seconds later (the launcher cannot signal a
# process on another machine). Local stops need no notice: the launcher signals them itself.
LAUNCH_STOPS = f"{PREFIX}/{LAUNCH}/stops"
ALL_LAUNCH = f"{PREFIX}/{LAUNCH}/**"  # every launcher notice: what only the launcher may publish

# Wildcards. `*` is one whole chunk; `$*` matches inside a chunk (zenoh rejects `layer*`).
# Agent wildcards also match the world's chunk ("swarm/world/alive" matches ALL_PRESENCE): use
# `is_agent_key` / `parse_agent_id` to tell them apart.
ALL = f"{PREFIX}/**"
ALL_WORLD = f"{PREFIX}/{WORLD}/**"
ALL_SCANS = f"{PREFIX}/*/scan"
ALL_LAYERS = f"{PREFIX}/*/layer$*"
ALL_TRAJS = f"{PREFIX}/*/traj"
ALL_PRESENCE = f"{PREFIX}/*/alive"

_AGENT_KEY = re.compile(rf"^{PREFIX}/(0|[1-9][0-9]*)/(scan|traj|alive|layer([1-9][0-9]*))$")

# Message kind carried on each key (codec/messages know the kinds); presence tokens carry none.
_WORLD_KINDS = {
    WORLD_CLOCK: "clock",
    WORLD_POSES: "poses",
    WORLD_EVENTS: "event",
    WORLD_RESULT: "result",
    WORLD_OBSTACLES: "obstacles",
    LAUNCH_KILLS: "event",
    LAUNCH_STOPS: "stop",
}


class KeyFormatError(ValueError):
    """A key expression is not one of the swarm's keys; the message names the key and what was expected."""


def _check_id(agent_id: int) -> int:
    # bool is an int subclass in Python; True is not agent 1.
    if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 0:
        raise KeyFormatError(f"agent id must be a non-negative int, got {agent_id!r}")
    return agent_id


def agent_prefix(agent_id: int) -> str:
    return f"{PREFIX}/{_check_id(agent_id)}"


def scan(agent_id: int) -> str:
    """World -> agent: LiDAR points and own state."""
    return f"{agent_prefix(agent_id)}/scan"


def layer(agent_id: int, k: int) -> str:
    """Agent -> neighbours: encoded features of GNN layer k (1..N_LAYERS)."""
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= N_LAYERS:
        raise KeyFormatError(f"layer index must be an int in 1..{N_LAYERS}, got {k!r}")
    return f"{agent_prefix(agent_id)}/layer{k}"


def layers_of(agent_id: int) -> str:
    """All layer keys of one agent (a wildcard)."""
    return f"{agent_prefix(agent_id)}/layer$*"


def traj(agent_id: int) -> str:
    """Agent -> world: the committed trajectory."""
    return f"{agent_prefix(agent_id)}/traj"


def presence(agent_id: int) -> str:
    """The agent's liveliness token key."""
    return f"{agent_prefix(agent_id)}/alive"


def _match(key: str) -> re.Match[str]:
    m = _AGENT_KEY.match(str(key))
    if m is None:
        raise KeyFormatError(
            f"{key!r} is not an agent key: expected '{PREFIX}/<id>/(scan|traj|alive|layer<k>)' "
            f"with <id> a non-negative int without leading zeros ('{WORLD}' is not an agent id)"
        )
    return m


def parse_agent_id(key: str) -> int:
    """The agent id in an agent key, e.g. 'swarm/12/layer3' -> 12; KeyFormatError otherwise."""
    return int(_match(key).group(1))


def parse_layer(key: str) -> tuple[int, int]:
    """(agent id, layer index) of a layer key, e.g. 'swarm/12/layer3' -> (12, 3)."""
    m = _match(key)
    if m.group(3) is None:
        raise KeyFormatError(f"{key!r} is not a layer key: expected '{PREFIX}/<id>/layer<k>'")
    k = int(m.group(3))
    if k > N_LAYERS:
        raise KeyFormatError(f"{key!r}: layer index {k} is outside 1..{N_LAYERS}")
    return int(m.group(1)), k


def agent_ids(keys: Iterable[str]) -> set[int]:
    """The agent ids among keys (e.g. `Bus.alive()`), skipping the world's and any other non-agent key."""
    return {int(m.group(1)) for m in map(_AGENT_KEY.match, keys) if m is not None}


def is_agent_key(key: str) -> bool:
    return _AGENT_KEY.match(str(key)) is not None


def kind_for_key(key: str) -> str:
    """The message kind a key carries ('scan', 'layer', 'traj', 'clock', ...); KeyFormatError if none.

    Lets a generic monitor subscribe to `swarm/**` and decode whatever arrives.
    """
    key = str(key)
    if key in _WORLD_KINDS:
        return _WORLD_KINDS[key]
    m = _match(key)
    chunk = m.group(2)
    if chunk == "alive":
        raise KeyFormatError(f"{key!r} is a presence (liveliness) key: it carries no message")
    return "layer" if chunk.startswith("layer") else chunk
