"""Tuning of the MADER-style expert (one frozen dataclass, `default_config()`), kept apart from the
drone's physical parameters (`agent.planners.base.DroneConfig`), which come from the scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.scan_guide import ScanGuideConfig


@dataclass(frozen=True)
class ExpertConfig:
    """Every knob of the expert. Margins are multiples of the drone radius d unless named `_m`."""

    # Safety. The world counts a collision when a drone centre comes within d of an obstacle surface
    # (2d of another drone's centre) and a margin breach within 2d of an obstacle surface. The expert
    # plans the drone centre's MINVO hulls to stay 2d from every obstacle surface (no breach) and 2d
    # from every other drone's centre hull; when planning it adds `agent_plan_extra_m` on top of the
    # agent margin, so that the check-recheck (done at exactly 2d) tolerates the small change of a
    # neighbour's plan between two ticks.
    obstacle_margin_d: float = 2.0
    agent_margin_d: float = 2.0
    agent_plan_extra_m: float = 0.10
    # When nothing is found with those margins (typically a drone already pressed against a margin,
    # whose next first segment cannot be proved apart, or a moving obstacle closing in), the search
    # is retried with the obstacle margin relaxed to this many d (still > d: no contact) and the agent
    # margin at exactly 2d. Plans made so may breach the 2d margin; the world reports breaches.
    relaxed_obstacle_margin_d: float = 1.3
    # A drone whose last plan pressed it against a margin cannot prove its next first segment apart
    # (that segment's MINVO hull bulges behind its start). The first segment's margin to each set is
    # therefore at most the current clearance minus `first_segment_allowance_m`, never below
    # `floor_margin_d` * d (obstacles; no contact) or 2d + 5 mm (drones).
    first_segment_allowance_m: float = 0.05
    floor_margin_d: float = 1.05
    # The QP asks for this much more clearance than the margin where the current iterate has it, so
    # plans do not end up exactly on a margin (which the relief above would then have to undo).
    qp_clearance_m: float = 0.03
    # Position samples of a moving obstacle per segment interval (ends included); the swept set is
    # bounded by the hull of these centres grown by speed * spacing / 2 (the speed column is a cap).
    obstacle_samples: int = 3

    # Global guidance (agent/expert/guidance.py): the local goal is the farthest point in sight within R
    # of path along a shortest path around the static obstacles, instead of the straight-line point
    # (which parks drones in pockets of trunks).
    guidance: bool = True
    # "global": the grid holds every static obstacle (the baseline). "sensed": only the static
    # obstacles whose surface lies within R + `sensed_extra_m` of the drone, rebuilt whenever that set
    # changes: the guide then knows no more than the LiDAR could show, so the data set's labels are a
    # function of what the learner senses (it kept the expert at 10/10 on forest-d10-n8).
    # "scan": agent/scan_guide.py on the drone's own scan, exactly the learner's goal feature
    # (PolicyConfig.goal_source "scan_guide"); the expert then needs the LiDAR (collect.py scans).
    # "scan_memory": the same with the guide's point memory (goal_source "scan_memory").
    guidance_scope: str = "global"
    # "scan" / "scan_memory": the narrower standoffs the scan guide may fall back on in a passage
    # (ScanGuideConfig.narrow_clearances_m), as the learner's goal feature does with
    # PolicyConfig.guide_narrow_m; empty: none.
    scan_guide_narrow_m: tuple[float, ...] = ()
    sensed_extra_m: float = 0.5
    sensed_padding_m: float = 2.0
    guidance_resolution_m: float = 0.5
    # Where that grid cuts the drone off from its goal (a passage narrower than the clearance plus
    # half a cell: the closed corridor's), the grid is rebuilt once at this finer resolution.
    guidance_fine_resolution_m: float = 0.25
    guidance_clearance_d: float = 2.0
    # A drone that has moved less than `stuck_distance_m` in `stuck_window_s` of sim time (and is not
    # at its goal) is stuck on an impassable route: the guide blocks that route ahead and solves again.
    stuck_window_s: float = 3.0
    stuck_distance_m: float = 0.5

    # Sampling search (the octopus search's role: a collision-free, dynamically feasible first guess).
    n_directions: int = 96  # end-point directions on a Fibonacci sphere (plus the local goal's)
    distances_m: tuple[float, ...] = (0.15, 0.35, 0.6, 0.9, 1.25, 1.6, 2.0, 2.5, 3.0)
    stop_at_end: bool = True  # trajectories end at rest, so a kept previous plan ends safely

    # Cost: jerk (smoothness) + goal_weight * |last control point - local goal|^2.
    jerk_weight: float = 2e-5
    goal_weight: float = 1.0

    # MADER's alternation: separating planes on the current iterate, then the QP, a few times.
    alternations: int = 3
    plane_range_m: float = 1.5  # pairs closer than this (gap along the plane) get planes in the QP
    limit_slack: float = 1e-3  # m/s, m/s^2: accepted excess over v_max / a_max (solver tolerance)

    def __post_init__(self) -> None:
        if not 0 < self.guidance_fine_resolution_m <= self.guidance_resolution_m:
            raise ValueError(
                "ExpertConfig.guidance_fine_resolution_m must be in (0, guidance_resolution_m], got "
                f"{self.guidance_fine_resolution_m}"
            )
        object.__setattr__(self, "scan_guide_narrow_m", tuple(float(c) for c in self.scan_guide_narrow_m))
        ScanGuideConfig(narrow_clearances_m=self.scan_guide_narrow_m)  # a bad ladder is refused, by name
        if self.guidance_scope not in GUIDANCE_SCOPES:
            raise ValueError(
                f"ExpertConfig.guidance_scope must be one of {GUIDANCE_SCOPES}, got {self.guidance_scope!r}"
            )


GUIDANCE_SCOPES = ("global", "sensed", "scan", "scan_memory")
# The scopes that follow the learner's scan guide, and the goal source each one equals.
SCAN_SCOPES = {"scan": "scan_guide", "scan_memory": "scan_memory"}


def default_config() -> ExpertConfig:
    return ExpertConfig()


def data_config() -> ExpertConfig:
    """The data-collection expert: guidance from what the drone could sense (see guidance_scope)."""
    return ExpertConfig(guidance_scope="sensed")
