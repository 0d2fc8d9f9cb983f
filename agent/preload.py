"""What an agent process imports before it can plan, by planner: the fork server (launch/zygote.py)
imports it once and forks agents from it, and the memory benchmark measures that shape."""

from __future__ import annotations

import gc
import importlib
import time

# What an agent imports, by planner: import only. Nothing here may open a Zenoh session or run a
# torch op (torch's intra-op thread pool must not exist before fork(): its threads would not be in
# the child). numpy's and scipy's OpenBLAS pools are stopped across fork() by OpenBLAS's own
# pthread_atfork handlers.
PRELOAD_COMMON = (
    "agent.__main__",
    "agent.node",
    "agent.planners",
    "agent.planners.direct",
    "agent.projection",
    "agent.guide_kernels",
    "comms.trajectory",
    "comms.scenario_files",
    "comms.bus",
    "comms.codec",
    "comms.keys",
    "comms.messages",
    "comms.neighbours",
    "comms.session",
)
PRELOAD = {
    "direct": PRELOAD_COMMON,
    "learned": (*PRELOAD_COMMON, "agent.planners.learned", "agent.policy.runtime"),
    "expert": (*PRELOAD_COMMON, "agent.planners.expert"),
}


def preload(planner: str) -> float:
    t0 = time.perf_counter()
    gc.disable()  # no collection between the imports and the freeze (it would leave holes in pages)
    for module in PRELOAD[planner]:
        importlib.import_module(module)
    # The guide's compiled search, loaded from numba's cache (or compiled) once here, not in each child.
    importlib.import_module("agent.guide_kernels").ready()
    gc.freeze()  # children's collections never touch (so never copy) the parent's objects
    return time.perf_counter() - t0
