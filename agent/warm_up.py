"""Warming an agent process up before its first real scan.

The first plans of a fresh process are many times slower than the rest: measured in a 16-drone
real-time run of the learned planner, 150-500 ms for the first tick's plans and 40-200 ms until the
tenth tick, against about 10 ms after (torch and numpy build kernels, caches and allocator pools on
first use). In real time those plans miss the first ticks, and a paced clock (world/pacing.py) would
slow down for a cost that is gone a second later. So the agent plans a few times on a made-up scan
first, with a throwaway planner: the real one starts with no memory of it.
"""

from __future__ import annotations

import time

import numpy as np

from agent.planners.base import Planner, ScanInput

WARM_UP_PLANS = 3


def made_up_scan(tick: int, t: float) -> ScanInput:
    """A drone at rest at the origin, its goal 5 m ahead behind a 2 x 2 m patch of returns 2 m away."""
    side = np.linspace(-1.0, 1.0, 15)
    ys, zs = np.meshgrid(side, side)
    points = np.stack([np.full(ys.size, 2.0), ys.ravel(), zs.ravel()], axis=1)
    zero = np.zeros(3)
    return ScanInput(
        tick=tick,
        t=t,
        points=points,
        position=zero,
        velocity=zero,
        acceleration=zero,
        quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
        goal=np.array([5.0, 0.0, 0.0]),
    )


def warm_up(planner: Planner, tick_dt: float, plans: int = WARM_UP_PLANS) -> float:
    """Plan `plans` times with `planner` (to be thrown away) on made-up scans, with its own messages
    of the last plan as a neighbour's; returns the wall seconds it took."""
    started = time.perf_counter()
    outgoing = None
    for tick in range(plans):
        scan = made_up_scan(tick, tick * tick_dt)
        neighbours = {} if outgoing is None or not planner.uses_layers else {1: outgoing}
        inference = planner.infer(scan, neighbours)
        planner.project(scan, inference)
        outgoing = inference.outgoing
    return time.perf_counter() - started
