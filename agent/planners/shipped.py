"""The models that ship in the project's models/ folder (models/README.md), and which of them a drone
flies by default: the learned planner's default model for a scenario's drone, and the model of each of
the study's learned rows (the network and its ablations, launch/evaluation/study.py)."""

from __future__ import annotations

from pathlib import Path

from agent.planners.base import DroneConfig
from agent.policy.ablations import ABLATIONS

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"
# The learned planner flies by default the first of these trained for the scenario's drone (limits,
# horizon, range); where none is, the default is the `direct` test planner.
SHIPPED_MODELS = (
    MODELS / "forest-d10-n8.pt",  # the kinematic quadrotor's limits (every kinematic scene)
    MODELS / "forest-d10-n8-crazyflie.pt",  # the Crazyflie 2's (the *-crazyflie scenes)
)
# The learned network and the paper's ablations (agent/policy/ablations.py): each is its own trained
# checkpoint, flown by the learned planner; an ablation's checkpoint must carry its switch.
MODEL_PLANNERS = ("learned", *ABLATIONS)
# The model each of those flies when no --checkpoint names another. The shipped recipe trains the
# max-pool encoder, so its own model is also the `no_dmon` row.
STUDY_MODELS = {
    name: MODELS / ("forest-d10-n8.pt" if name in ("learned", "no_dmon") else f"forest-d10-n8-{name}.pt")
    for name in MODEL_PLANNERS
}


def limits_mismatch(checkpoint: Path, drone: DroneConfig) -> str | None:
    """None when `checkpoint` was trained for `drone` (limits, horizon, range); else the differences,
    in words (the learned planner's own check)."""
    from agent.policy.checkpoint import drone_mismatch, load_checkpoint  # torch, only when a model is there

    off = drone_mismatch(load_checkpoint(checkpoint).config, drone)
    return "; ".join(off) if off else None


def shipped_model_for(drone: DroneConfig) -> tuple[Path | None, str | None]:
    """(the first shipped model trained for `drone`, None), or (None, why there is none)."""
    present = [path for path in SHIPPED_MODELS if path.is_file()]
    if not present:
        absent = ", ".join(shown_path(path) for path in SHIPPED_MODELS)
        return None, f"no trained model ships yet ({absent}: absent)"
    reasons = []
    for path in present:
        off = limits_mismatch(path, drone)
        if off is None:
            return path, None
        reasons.append(f"{shown_path(path)} was trained for other limits: {off}")
    return None, "; ".join(reasons)


def shown_path(path: str | Path) -> str:
    """A model's path as the messages name it: relative to the project when inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)
