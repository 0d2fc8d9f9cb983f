"""The privileged MADER-style expert (Tordesillas & How, 2021), the paper's data source and baseline:
grown hulls of obstacles and committed trajectories (`hulls`), a sampling search for a first guess
(`search`), separating planes + QP alternation (`qp`, `core`), all world-frame and messaging-free.
`agent/planners/expert.py` wraps it as the `expert` planner; `launch/evaluation/inprocess.py` flies
it without Zenoh.
"""

from agent.expert.config import ExpertConfig, default_config
from agent.expert.core import Expert, Replan, Trajectory

__all__ = ["Expert", "ExpertConfig", "Replan", "Trajectory", "default_config"]
