"""One planner's settings, resolved once for every front end that flies a planner: the agent process
(`python -m agent`), launch/swarm.py and its remote hosts (launch/host.py), launch/evaluate.py and
its study, training's closed-loop checks, the benchmarks and the saliency figures.

`add_planner_args` adds the planner flags, each once, with defaults None ("not given"); `resolve`
(from keyword values) and `settings_from_args` (from parsed flags) fill in what was not given, for one
drone, in sim time or in real time, by the defaults below: a given flag always wins. The result, a
`PlannerSettings`, is validated when made, and gives the planner (`build`), the agent's flags that
give it back exactly (`to_argv`) and the launchers' line about it (`describe`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

from agent.corridor import CorridorConfig
from agent.expert.config import GUIDANCE_SCOPES, ExpertConfig
from agent.planners import PLANNERS, DroneConfig, Planner, make_planner
from agent.planners.shipped import shipped_model_for, shown_path
from agent.policy.config import GNN_LAYERS
from agent.projection_daqp import QP_SOLVERS
from agent.scan_guide import GOAL_SOURCES

# Planners flown in process only (launch/evaluate.py and its study): no agent process flies them.
IN_PROCESS_PLANNERS = ("expert-projected",)  # agent/planners/expert_projected.py
CORRIDOR_PLANNERS = ("learned", "direct")  # the planners that fly inside a scan corridor
# The learned planner flies inside its scan corridor by default (models/README.md: the network alone
# does not keep clear of trunks); `--corridor off` flies the paper's projection alone. The clearance is
# this many drone radii (limits.radius): 0.3 m for the kinematic drone (0.15 m), 0.2 m for the
# Crazyflie (0.1 m). Measured with the Crazyflie model on its test seeds: at 0.3 m six missions of 20
# timed out in gaps the corridor would not let the drone into, at 0.2 m fewer
# (models/forest-d10-n8-crazyflie.md).
DEFAULT_CORRIDOR_RADII = 2.0
# Claiming half of each return's distance: measured on forest-d10-n8's test seeds it cut the learned
# planner's collisions with moving obstacles (docs/decisions.md).
DEFAULT_CORRIDOR_SHARE = 0.5
# In real time the learned planner's scan guide searches its route on one tick in 2 (staggered by drone
# id), keeping its last target in between: measured on forest-d10-n8's test seeds the shipped model flew
# 17/20 missions either way (docs/decisions.md). One tick in 4 saves more CPU (8 agents
# on a 2-core AMD VM answered 74-85 % of ticks in time against 48-51 %) but flies worse in process:
# the Crazyflie model 15/20 missions and a collision against 19/20 and none, the kinematic one 49/60
# against 52/60 (docs/decisions.md). Sim time keeps every tick (its CPU does not change the outcome).
REAL_TIME_GUIDE_EVERY = 2
# In real time the learned planner's projection is solved by DAQP (agent/projection_daqp.py): the same
# problem, exact where ProxQP stops at its tolerance, 6.8x less CPU per call on a recorded flight.
REAL_TIME_QP = "daqp"
# In real time the learned planner's GNN layers (and its PointNet) run in numpy
# (agent/policy/numpy_layers.py): torch's numbers within 1e-5, less CPU per plan (docs/benchmarks.md).
REAL_TIME_GNN_LAYERS = "numpy"
# Everywhere else (sim time, and every other planner) the reference settings the model cards were
# measured with: the guide's route every tick, ProxQP, the GNN in torch; the expert guided globally.
REFERENCE_GUIDE_EVERY = 1
REFERENCE_QP = "proxqp"
REFERENCE_GNN_LAYERS = "torch"
DEFAULT_GUIDANCE = "global"


def default_corridor_m(drone_radius: float) -> float:
    """The learned planner's default corridor clearance for drones of this radius (m)."""
    return round(DEFAULT_CORRIDOR_RADII * drone_radius, 6)


@dataclass(frozen=True)
class PlannerSettings:
    """What one planner flies with, every default filled in (`resolve`). planner: a name of
    agent.planners.PLANNERS or IN_PROCESS_PLANNERS; checkpoint: the learned planner's model; budget_s:
    the expert's seconds per replan (None: unlimited); corridor: direct's and learned's scan corridor
    (None: off); goal_source: what direct aims at, or the learned planner's override of its checkpoint's
    goal feature (None: the planner's own); guide_every: the scan guide's route searched on one tick in
    K; qp: the projection's solver; gnn_layers: the learned planner's GNN layers in torch or numpy;
    narrow_passages: the guide falls back on the corridor's bare clearance (agent/scan_guide.py
    narrow_clearances_m); constraint_row: the learned planner projects with its learned row (False: the
    limits only, a diagnostic); guidance: the expert's guidance scope (ExpertConfig.guidance_scope).
    ValueError, naming the flag, for a value that cannot fly."""

    planner: str
    checkpoint: str | None = None
    budget_s: float | None = None
    corridor: CorridorConfig | None = None
    goal_source: str | None = None
    guide_every: int = REFERENCE_GUIDE_EVERY
    qp: str = REFERENCE_QP
    gnn_layers: str = REFERENCE_GNN_LAYERS
    narrow_passages: bool = False
    constraint_row: bool = True
    guidance: str = DEFAULT_GUIDANCE

    def __post_init__(self) -> None:
        valid = sorted([*PLANNERS, *IN_PROCESS_PLANNERS])
        if self.planner not in valid:
            raise ValueError(
                f"unknown planner {self.planner!r} (--planner); valid planners: {', '.join(valid)}"
            )
        if self.checkpoint is not None:
            object.__setattr__(self, "checkpoint", str(self.checkpoint))  # a Path as given, kept as text
        if self.planner == "learned" and self.checkpoint is None:
            raise ValueError("the learned planner needs a trained model: --checkpoint PATH")
        if self.budget_s is not None and not (math.isfinite(self.budget_s) and self.budget_s > 0):
            raise ValueError(f"the expert's --budget-s must be positive seconds, got {self.budget_s}")
        if self.corridor is not None and self.planner not in CORRIDOR_PLANNERS:
            raise ValueError(f"--corridor applies to the learned and direct planners, not {self.planner!r}")
        for flag, value, choices in (
            ("--goal-source", self.goal_source, (None, *GOAL_SOURCES)),
            ("--qp", self.qp, QP_SOLVERS),
            ("--gnn-layers", self.gnn_layers, GNN_LAYERS),
            ("--guidance", self.guidance, GUIDANCE_SCOPES),
        ):
            if value not in choices:
                names = ", ".join(c for c in choices if c is not None)
                raise ValueError(f"{flag} must be one of {names}, got {value!r}")
        whole = isinstance(self.guide_every, int) and not isinstance(self.guide_every, bool)
        if not whole or self.guide_every < 1:
            raise ValueError(f"--guide-every must be >= 1 (ticks per route search), got {self.guide_every}")

    @property
    def expert_config(self) -> ExpertConfig:
        """The expert's tuning: the defaults, guided as `guidance` says."""
        return ExpertConfig(guidance_scope=self.guidance)

    def build(self, drone: DroneConfig, agent_id: int, sim_time: bool) -> Planner:
        """The planner of drone `agent_id`. Sim time must repeat exactly: cold QP solves there, warm
        ones in real time (agent.projection.Projector). ValueError / FileNotFoundError /
        NotImplementedError for a model that cannot fly this drone."""
        if self.planner == "expert-projected":
            from agent.planners.expert import ExpertPlanner
            from agent.planners.expert_projected import ExpertThroughProjection

            # Its expert plans without a time budget, as the data set's labels are made (launch/collect.py).
            expert = ExpertPlanner(drone, agent_id, expert_config=self.expert_config)
            return ExpertThroughProjection(expert)  # type: ignore[return-value]
        return make_planner(
            self.planner,
            drone,
            checkpoint=self.checkpoint,
            warm_start=not sim_time,
            agent_id=agent_id,  # the expert's id; direct's and learned's guide phase
            budget_s=self.budget_s,
            corridor=self.corridor,
            goal_source=self.goal_source,
            guide_every=self.guide_every,
            qp=self.qp,
            gnn_layers=self.gnn_layers,
            narrow_passages=self.narrow_passages,
            constraint_row=self.constraint_row,
            expert_config=self.expert_config,
        )

    def to_argv(self) -> list[str]:
        """The `python -m agent` flags (launch/swarm.py takes the same) that resolve back to exactly
        these settings, in sim time and in real time: each setting whose default depends on the
        planner, the drone or the clock is written out, the others where they differ from theirs.
        ValueError for settings no agent flag carries (an in-process planner, a corridor tuned beyond
        its clearance and share)."""
        if self.planner in IN_PROCESS_PLANNERS:
            raise ValueError(
                f"planner {self.planner!r} flies in process only (launch/evaluate.py): no agent process"
                " flies it"
            )
        argv = ["--planner", self.planner]
        if self.checkpoint is not None:
            argv += ["--checkpoint", self.checkpoint]
        if self.budget_s is not None:
            argv += ["--budget-s", str(float(self.budget_s))]
        if self.corridor is None:
            argv += ["--corridor", "off"]
        else:
            clearance, share = self.corridor.clearance_m, self.corridor.share
            if self.corridor != CorridorConfig(clearance, share=share):
                raise ValueError(
                    f"the agent's flags carry a corridor's clearance and share only, not {self.corridor}"
                )
            argv += ["--corridor", str(float(clearance)), "--corridor-share", str(float(share))]
        if self.goal_source is not None:
            argv += ["--goal-source", self.goal_source]
        argv += ["--guide-every", str(self.guide_every), "--qp", self.qp, "--gnn-layers", self.gnn_layers]
        if self.narrow_passages:
            argv.append("--narrow-passages")
        if not self.constraint_row:
            argv.append("--no-constraint-row")
        if self.guidance != DEFAULT_GUIDANCE:
            argv += ["--guidance", self.guidance]
        return argv

    def describe(self) -> str:
        """One line about what flies, as the launchers print it after `swarm: `."""
        corridor = (
            "off" if self.corridor is None else f"{self.corridor.clearance_m} m, share {self.corridor.share}"
        )
        if self.planner == "learned":
            guide = "" if self.guide_every == 1 else f", scan guide's route every {self.guide_every} ticks"
            return (
                f"planner 'learned', model {shown_path(self.checkpoint)}, scan corridor {corridor}{guide},"
                f" QP {self.qp}, GNN layers {self.gnn_layers}"
            )
        if self.planner == "direct" and self.goal_source in ("scan_guide", "scan_memory"):
            return (
                f"planner 'direct' along the scan guide ({self.goal_source}; geometric, not the paper's),"
                f" scan corridor {corridor}"
            )
        if self.planner == "direct":
            return "planner 'direct' (runtime test planner: flies straight at the goal, avoids nothing)"
        budget = "unlimited" if self.budget_s is None else f"{self.budget_s:g} s"
        return (
            f"planner {self.planner!r} (privileged MADER-style baseline: the world's exact obstacles),"
            f" guidance {self.guidance}, budget per replan {budget}"
        )


def resolve(
    drone: DroneConfig,
    sim_time: bool,
    *,
    planner: str | None = None,
    checkpoint: str | None = None,
    budget_s: float | None = None,
    corridor: str | float | None = None,
    corridor_share: float | None = None,
    goal_source: str | None = None,
    guide_every: int | None = None,
    qp: str | None = None,
    gnn_layers: str | None = None,
    narrow_passages: bool = False,
    constraint_row: bool = True,
    guidance: str | None = None,
    say: Callable[[str], object] | None = None,
) -> PlannerSettings:
    """The settings the given values ask for (None: not given) for `drone`, in sim time or in real
    time. Not given: the planner is `learned` with the first shipped model trained for the drone
    (agent/planners/shipped.py), else `direct` (and `say` hears why); the learned planner's model the
    shipped one; its corridor DEFAULT_CORRIDOR_RADII drone radii (off for the others; `corridor`
    takes metres or 'off'), claiming DEFAULT_CORRIDOR_SHARE; in real time its guide_every, qp and
    gnn_layers the REAL_TIME_* values, the REFERENCE_* ones elsewhere. ValueError naming the flag."""
    if planner is None or (planner == "learned" and checkpoint is None):
        shipped, no_shipped = shipped_model_for(drone)
        if planner is None:
            planner = "learned" if shipped is not None else "direct"
            if planner == "direct" and say is not None:
                say(f"not flying the learned planner by default: {no_shipped}")
        if planner == "learned" and checkpoint is None:
            if shipped is None:
                raise ValueError(f"--planner learned needs --checkpoint PATH: {no_shipped}")
            checkpoint = str(shipped)
    real_time_learned = planner == "learned" and not sim_time
    return PlannerSettings(
        planner=planner,
        checkpoint=checkpoint,
        budget_s=None if budget_s is None else float(budget_s),
        corridor=_corridor(corridor, corridor_share, planner, drone.radius),
        goal_source=goal_source,
        guide_every=_given(
            guide_every, REAL_TIME_GUIDE_EVERY if real_time_learned else REFERENCE_GUIDE_EVERY
        ),
        qp=_given(qp, REAL_TIME_QP if real_time_learned else REFERENCE_QP),
        gnn_layers=_given(gnn_layers, REAL_TIME_GNN_LAYERS if real_time_learned else REFERENCE_GNN_LAYERS),
        narrow_passages=bool(narrow_passages),
        constraint_row=bool(constraint_row),
        guidance=_given(guidance, DEFAULT_GUIDANCE),
    )


def _given(value: Any, default: Any) -> Any:
    return default if value is None else value


def _corridor(
    value: str | float | None, share: float | None, planner: str, drone_radius: float
) -> CorridorConfig | None:
    """--corridor (metres or 'off') and --corridor-share as given, or the planner's defaults."""
    if value is None:
        clearance = default_corridor_m(drone_radius) if planner == "learned" else None
    elif isinstance(value, str) and value.strip().lower() == "off":
        clearance = None
    else:
        try:
            clearance = float(value)
        except ValueError:
            raise ValueError(f"--corridor takes metres or 'off', got {value!r}") from None
        if not (math.isfinite(clearance) and clearance > 0):
            raise ValueError(f"--corridor must be positive metres (or 'off'), got {value!r}")
    if clearance is None:
        return None
    share = DEFAULT_CORRIDOR_SHARE if share is None else float(share)
    if not 0 < share <= 1:
        raise ValueError(f"--corridor-share must be in (0, 1], got {share:g}")
    return CorridorConfig(clearance, share=share)


# Each planner flag's attribute (argparse dest); the resolver reads these names.
PLANNER_DESTS = (
    "planner",
    "checkpoint",
    "budget_s",
    "corridor",
    "corridor_share",
    "goal_source",
    "guide_every",
    "qp",
    "gnn_layers",
    "narrow_passages",
    "no_constraint_row",
    "guidance",
)


def add_planner_args(
    parser: argparse.ArgumentParser,
    planners: Sequence[str] = tuple(sorted(PLANNERS)),
    omit: Collection[str] = (),
) -> None:
    """The planner flags (`settings_from_args` reads them), each defaulting to None or False (not
    given): `planners` are --planner's choices; `omit` names flags (by dest) the front end sets itself."""
    unknown = set(omit) - set(PLANNER_DESTS)
    if unknown:
        raise ValueError(f"add_planner_args: no planner flag {', '.join(sorted(unknown))}")
    group = parser.add_argument_group("planner (agent/planners/settings.py)")

    def add(dest: str, flag: str, **options: Any) -> None:
        if dest not in omit:
            group.add_argument(flag, dest=dest, **options)

    in_process = ", expert-projected (the expert's label through the projection)"
    add(
        "planner",
        "--planner",
        choices=planners,
        default=None,
        help="direct (the runtime test planner), learned (the paper's network), expert (the privileged"
        " MADER-style baseline)" + (in_process if "expert-projected" in planners else "") + "; default:"
        " learned with the first shipped model trained for the scenario's drone, else direct",
    )
    add(
        "checkpoint",
        "--checkpoint",
        default=None,
        help="the learned planner's model (default: the shipped one trained for the scenario's drone,"
        " agent/planners/shipped.py)",
    )
    add(
        "budget_s",
        "--budget-s",
        type=float,
        default=None,
        help="expert: time budget per replan in seconds (default unlimited; the paper's baseline: 0.35)",
    )
    add(
        "corridor",
        "--corridor",
        default=None,
        metavar="CLEARANCE_M|off",
        help="learned/direct: keep each plan inside the drone's scan corridor with this clearance"
        f" (agent/corridor.py; default {DEFAULT_CORRIDOR_RADII:g} drone radii for the learned planner:"
        " 0.3 m on the kinematic scenes, 0.2 m on the Crazyflie ones; off for direct)",
    )
    add(
        "corridor_share",
        "--corridor-share",
        type=float,
        default=None,
        help="with the corridor: the fraction of each return's distance a drone may claim (0.5: buffered"
        " Voronoi cells, so drones flying at each other keep apart; 1: up to the clearance; default"
        f" {DEFAULT_CORRIDOR_SHARE:g})",
    )
    add(
        "goal_source",
        "--goal-source",
        choices=GOAL_SOURCES,
        default=None,
        help="direct: aim straight at the goal (default) or along the scan guide (agent/scan_guide.py;"
        " with --corridor 0.3 the straight line goes round trunks); learned: the checkpoint's unless given",
    )
    add(
        "guide_every",
        "--guide-every",
        type=int,
        default=None,
        metavar="K",
        help="direct/learned with a scan guide: each drone searches the guide's route on one tick in K"
        " (staggered by drone id), keeping the last target in between; saves CPU (default:"
        f" {REAL_TIME_GUIDE_EVERY} for the learned planner in real time, else 1: every tick)",
    )
    add(
        "qp",
        "--qp",
        choices=QP_SOLVERS,
        default=None,
        help="direct/learned: the projection's QP solver, ProxQP or DAQP (agent/projection_daqp.py: the"
        f" same problem at a fraction of the CPU; default: {REAL_TIME_QP} for the learned planner in real"
        " time, else proxqp)",
    )
    add(
        "gnn_layers",
        "--gnn-layers",
        choices=GNN_LAYERS,
        default=None,
        help="learned: the GNN layers and PointNet in torch or numpy (agent/policy/numpy_layers.py: the"
        f" same numbers within 1e-5, less CPU; default: {REAL_TIME_GNN_LAYERS} in real time, else torch)",
    )
    add(
        "narrow_passages",
        "--narrow-passages",
        action="store_true",
        help="direct/learned with a corridor and a scan guide: where no route keeps the corridor's"
        " standoff (clearance / share), or a narrower one is 2 m shorter, route at its bare clearance"
        " and let the corridor claim that much room (agent/scan_guide.py narrow_clearances_m)",
    )
    add(
        "no_constraint_row",
        "--no-constraint-row",
        action="store_true",
        help="learned: project onto the limits only, without the learned row (diagnostic)",
    )
    add(
        "guidance",
        "--guidance",
        choices=GUIDANCE_SCOPES,
        default=None,
        help="expert: guide around every static obstacle (global, the default), only those within R"
        " (sensed), or along the drone's own scan guide (scan, scan_memory; agent/expert/config.py)",
    )


def settings_from_args(
    args: argparse.Namespace,
    drone: DroneConfig,
    sim_time: bool,
    say: Callable[[str], object] | None = None,
    **given: Any,
) -> PlannerSettings:
    """`resolve` on the flags `add_planner_args` added (a flag the parser lacks counts as not given);
    `given` overrides them by resolve's names (a front end's own value, e.g. its --checkpoint)."""
    values = {dest: getattr(args, dest, None) for dest in PLANNER_DESTS}
    values["narrow_passages"] = bool(values["narrow_passages"])
    values["constraint_row"] = not values.pop("no_constraint_row")
    values.update(given)
    return resolve(drone, sim_time, say=say, **values)


def settings_from_argv(argv: Sequence[str], drone: DroneConfig, sim_time: bool) -> PlannerSettings:
    """The settings a command line of planner flags asks for (`to_argv`'s, say): argparse's usage
    error (SystemExit) for a flag it does not know."""
    parser = argparse.ArgumentParser(prog="planner flags", add_help=False)
    add_planner_args(parser, planners=tuple(sorted([*PLANNERS, *IN_PROCESS_PLANNERS])))
    return settings_from_args(parser.parse_args(list(argv)), drone, sim_time)
