"""The paper's ablations as one table: the training switch that makes each model and the check that a
checkpoint's PolicyConfig is that model.

launch/reproduce.py `--ablation NAME` applies `train_options` to every train stage of a recipe (the data
stages are shared), and the study (launch/evaluation/study.py) refuses a checkpoint flown under a name
whose `check` fails.

The shipped recipe already trains the max-pool encoder (the paper's "w/o DMoN"; DMoN's losses stayed at
their uninformative start, models/forest-d10-n8.md), so its own model *is* `no_dmon`, and the DMoN
contrast runs the other way: `with_dmon` is the recipe with the paper's encoder put back.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from agent.policy.config import PolicyConfig


@dataclass(frozen=True)
class Ablation:
    name: str
    label: str  # the paper's name, for legends
    train_options: Mapping[str, Any]  # launch/train.py options (recipe spelling) that make the model
    check: Callable[[PolicyConfig], bool]
    switch: str  # what `check` requires, for error messages
    # Options that help that model train without making it a different model (not compared with a
    # recipe's own when refusing an ablation it already is).
    training_aids: Mapping[str, Any] = field(default_factory=dict)


ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in (
        Ablation("no_gnn", "ours w/o GNN", {"no_gnn": True}, lambda c: not c.gnn, "gnn=False"),
        Ablation(
            "no_opt",
            "ours w/o opt",
            {"no_constraint": True},
            lambda c: not c.use_constraint,
            "use_constraint=False",
        ),
        Ablation(
            "pointnetpp",
            "ours w/ PointNet++",
            {"point_encoder": "pointnet2_maxpool"},
            lambda c: c.point_encoder == "pointnet2_maxpool",
            "point_encoder='pointnet2_maxpool'",
        ),
        Ablation(
            "no_dmon",
            "ours w/o DMoN",
            {"point_encoder": "pointnet_maxpool"},
            lambda c: c.point_encoder == "pointnet_maxpool",
            "point_encoder='pointnet_maxpool'",
        ),
        # The assignment weights x30 at init leave DMoN's uniform-assignment saddle
        # (models/forest-d10-n8-ablations.md).
        Ablation(
            "with_dmon",
            "ours w/ DMoN",
            {"point_encoder": "pointnet_dmon"},
            lambda c: c.point_encoder == "pointnet_dmon",
            "point_encoder='pointnet_dmon'",
            training_aids={"dmon_init_scale": 30.0},
        ),
    )
}


class AblationError(ValueError):
    """An ablation that does not exist, or one a recipe already is."""


def ablated_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """A train stage's options with ablation `name` applied; refused when they already are that ablation
    (its model would be the recipe's own)."""
    if name not in ABLATIONS:
        raise AblationError(f"unknown ablation {name!r}; valid: {', '.join(ABLATIONS)}")
    ablation = ABLATIONS[name]
    if all(options.get(key) == value for key, value in ablation.train_options.items()):
        switch = dict(ablation.train_options)
        raise AblationError(f"the recipe already trains with {switch}: its own model is the {name!r} row")
    return {**options, **ablation.train_options, **ablation.training_aids}
