"""The learned planner of Marino et al. (RA-L 2024): PointNet + DMoN + MAGAT layers + QP (README.md).

Import the modules you need (`agent.policy.runtime` for the agent process, `agent.policy.model` for
training); this package imports nothing itself, so `agent.policy.config` stays cheap.
"""
