"""Saliency computed in the viewer: no process publishes PointBackProp saliency (no key of the wire
contract carries it), so `--saliency CHECKPOINT` computes it here from each received scan with that
checkpoint's PointNet. It shows what that network attends to in that scan, not a value an agent sent; an
agent-published saliency would plug in at `SwarmViz(saliency=...)` (launch/viewing/swarm_viz.py)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

Saliency = Callable[[int, Mapping[str, Any]], "np.ndarray | None"]


def saliency_from_checkpoint(path: str | Path) -> Saliency:
    """saliency(agent, scan message) -> (m,) values in [0, 1]: PointBackProp under the checkpoint's
    PointNet (agent/policy/saliency.py scan_saliency, as launch/saliency_failure.py computes it). torch is
    imported here, only when asked for."""
    from agent.policy.checkpoint import load_policy
    from agent.policy.saliency import scan_saliency

    model = load_policy(path)
    scan_saliency(model, np.zeros((1, 3)))  # ValueError now when the encoder is not a PointNet

    def saliency(agent: int, msg: Mapping[str, Any]) -> np.ndarray | None:
        points = np.asarray(msg["points"]).reshape(-1, 3)
        if not len(points):
            return None
        return scan_saliency(model, points)

    return saliency
