"""Planners an agent process can run, by name: one registry whose error lists what exists.

Every planner turns one scan (the drone's own sensing and state) plus its neighbours' encoded
messages into an ego-frame trajectory q (30 numbers, docs/INTERFACES.md). `direct` is a runtime
test planner (it does not avoid obstacles); `learned` is the paper's network; `expert` is the
privileged MADER-style baseline (it alone reads the world's exact obstacles and the other drones'
trajectories: agent/node.py's PrivilegedFeed).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from agent.planners.base import DroneConfig, Inference, Plan, Planner, ScanInput, local_goal
from agent.planners.direct import DirectPlanner

__all__ = [
    "DroneConfig",
    "Inference",
    "Plan",
    "Planner",
    "ScanInput",
    "local_goal",
    "make_planner",
    "PLANNERS",
]


def _guide_rate(options: dict[str, Any]) -> dict[str, int]:
    """The scan guide's route rate from the `guide_every` option, its phase from `agent_id`: drones
    search on different ticks, not all on the same one (ScanGuideConfig.route_phase)."""
    every = 1 if options.get("guide_every") is None else int(options["guide_every"])
    if every < 1:
        raise ValueError(f"guide_every (ticks per scan guide route search) must be >= 1, got {every}")
    return {"guide_every": every, "guide_phase": int(options.get("agent_id", 0)) % every}


def _learned(config: DroneConfig, options: dict[str, Any]) -> Planner:
    from agent.planners.learned import LearnedPlanner  # torch is imported only by learned agents

    return LearnedPlanner(
        config,
        checkpoint=options.get("checkpoint"),
        warm_start=options.get("warm_start", True),
        constraint_row=options.get("constraint_row", True),
        corridor=options.get("corridor"),
        goal_source=options.get("goal_source"),
        qp=options.get("qp") or "proxqp",
        gnn_layers=options.get("gnn_layers") or "torch",
        narrow_passages=bool(options.get("narrow_passages", False)),
        **_guide_rate(options),
    )


def _expert(config: DroneConfig, options: dict[str, Any]) -> Planner:
    from agent.planners.expert import ExpertPlanner

    budget = options.get("budget_s")
    if budget is not None and not budget > 0:
        raise ValueError(f"the expert's --budget-s must be positive seconds, got {budget}")
    return ExpertPlanner(
        config,
        agent_id=options.get("agent_id", 0),
        budget_s=budget,
        expert_config=options.get("expert_config"),
    )


PLANNERS: dict[str, Callable[[DroneConfig, dict[str, Any]], Planner]] = {
    "direct": lambda config, options: DirectPlanner(
        config,
        warm_start=options.get("warm_start", True),
        corridor=options.get("corridor"),
        goal_source=options.get("goal_source") or "straight",
        qp=options.get("qp") or "proxqp",
        narrow_passages=bool(options.get("narrow_passages", False)),
        **_guide_rate(options),
    ),
    "learned": _learned,
    "expert": _expert,
}


def make_planner(name: str, config: DroneConfig, **options: Any) -> Planner:
    """Build a planner by name; unknown names raise a ValueError listing the valid ones. Options:
    `checkpoint` (learned), `warm_start` (False in sim time: see agent.projection.Projector),
    `agent_id` (expert; direct and learned: the guide's phase) and `budget_s` (expert), `corridor`
    (a CorridorConfig: direct and learned keep their plans inside the scan's free region,
    agent/corridor.py), `goal_source` ("straight" or "scan_guide": what direct aims at; for
    learned, an override of the checkpoint's goal feature), `guide_every` (direct and learned: the
    scan guide searches its route on one tick in K, drone `agent_id` at phase agent_id % K so that
    drones search on different ticks; default 1, every tick), `qp` (direct and learned: the solver of
    eq. (1), "proxqp" (default) or "daqp", agent/projection_daqp.py), `gnn_layers` (learned: "torch",
    the default, or "numpy", agent/policy/numpy_layers.py), `narrow_passages` (direct and learned: the
    guide's fallback on the corridor's bare clearance), `constraint_row` (learned: False projects onto
    the limits only), `expert_config` (expert: an ExpertConfig). agent/planners/settings.py resolves
    these from the planner flags, defaults included."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(sorted(PLANNERS))}") from None
    return factory(config, options)
