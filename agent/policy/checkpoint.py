"""Saving and loading PolicyNet checkpoints: weights plus the PolicyConfig that built them (and free
metadata), so a checkpoint alone rebuilds the network. Training writes them; runtime.py loads them.

Files are written atomically (temporary file in the same directory, then os.replace), so a reader
never sees half a checkpoint, and read with torch.load(weights_only=True), which runs no pickled code.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent.planners.base import DroneConfig
from agent.policy.config import ConfigError, PolicyConfig
from agent.policy.files import write_atomically
from agent.policy.model import PolicyNet

CHECKPOINT_FORMAT = "pcswarm-policy"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file exists but cannot be used; the message names the file."""


@dataclass(frozen=True)
class Checkpoint:
    model: PolicyNet
    config: PolicyConfig
    meta: dict[str, Any]


def save_checkpoint(
    path: str | Path,
    model: PolicyNet,
    config: PolicyConfig | None = None,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write model weights, its config and `meta` (JSON-like: numbers, strings, lists, dicts) to path."""
    path = Path(path)
    config = model.config if config is None else config
    if config != model.config:
        raise ValueError(f"{path}: the config given differs from the one the model was built with")
    meta = dict(meta or {})
    try:
        json.dumps(meta)  # the safe loader reads plain types only; fail here, not at load time
    except TypeError as exc:
        raise ValueError(f"{path}: checkpoint meta must be JSON-like: {exc}") from None
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config.to_dict(),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    write_atomically(path, lambda f: torch.save(payload, f))
    return path


def drone_mismatch(trained: PolicyConfig, drone: DroneConfig) -> list[str]:
    """How the drone a checkpoint was trained for differs from `drone` (velocity and acceleration
    limits, horizon, sensing range), one phrase per difference; empty when they agree to float
    tolerance. The planner refuses such a checkpoint, and the launcher skips it as a default."""
    return [
        f"{name}: checkpoint {theirs}, scenario {ours}"
        for name, theirs, ours in (
            ("v_max", tuple(trained.v_max), tuple(map(float, drone.limits.v_max))),
            ("a_max", tuple(trained.a_max), tuple(map(float, drone.limits.a_max))),
            ("horizon", trained.horizon, drone.horizon),
            ("sensing range R", trained.R, drone.sensing_range),
        )
        if not np.allclose(theirs, ours)
    ]


def load_checkpoint(path: str | Path, mapped: bool = False) -> Checkpoint:
    """Read a checkpoint; FileNotFoundError if absent, CheckpointError if it is not a valid one.

    mapped: the weights stay in the file, memory-mapped (torch.load(mmap=True), then assigned to the
    model without a copy), for inference only. Why: every process that maps the same file reads the
    same physical pages, so N agents on one machine keep one copy of the 5.5 MB of weights in the
    shared caches instead of N. Measured with 16 drones in one process (`bench.py --only shipped`):
    the GNN's p50 per plan 1.0 -> 0.7-0.8 ms with one model for all.
    The mapping is private (copy on write): a write to a weight stays in the writing process."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=mapped)
    except Exception as exc:  # torch raises several types for truncated or foreign files
        # torch's messages run to paragraphs; their first line says what went wrong.
        first_line = (str(exc).strip().splitlines() or [""])[0][:200]
        reason = f"{type(exc).__name__}: {first_line}"
        raise CheckpointError(f"{path}: not a policy checkpoint ({reason})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')!r}, this code reads {CHECKPOINT_VERSION}"
        )
    try:
        config = PolicyConfig.from_dict(payload["config"])
    except (KeyError, ConfigError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad config in checkpoint: {exc}") from None
    model = PolicyNet(config)
    try:
        model.load_state_dict(payload["state_dict"], strict=True, assign=mapped)
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: weights do not match the stored config: {exc}") from None
    model.eval()
    return Checkpoint(model, config, dict(payload.get("meta") or {}))


def load_policy(path: str | Path) -> PolicyNet:
    """The PolicyNet stored at path, in eval mode (see load_checkpoint for the errors)."""
    return load_checkpoint(path).model
