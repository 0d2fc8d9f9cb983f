"""`python launch/reproduce.py models/forest-d10-n8.recipe.yaml`: rebuild a shipped model from its recipe.

A recipe (YAML, validated on load) names a scenario, a work folder and a list of stages, each a call of
launch/collect.py (expert data or a DAgger round) or launch/train.py with the options written in the
file. Stages run in order; every stage is resumable (collection skips missions already written,
training continues from its `.resume.pt`), and a finished stage leaves `<work>/<stage>.done` with the
options it ran with, so running the same command again after an interruption carries on where it
stopped, and a recipe edited since is refused instead of mixing old outputs with new options. The last stage's
checkpoint is copied to the recipe's `output`.

`--ablation NAME` (agent/policy/ablations.py: no_gnn, no_opt, pointnetpp, no_dmon, with_dmon) trains the
same recipe with that one switch: the data stages are the recipe's own (shared, run once), the train
stages write under `<work>/ablation-NAME/`, and the model goes to `output` with `-NAME` before `.pt`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from agent.policy.ablations import ABLATIONS, AblationError, ablated_options
from launch import collect, train
from launch.paths import ROOT

_COLLECT_KEYS = {
    "seeds", "out", "random", "workers", "guidance", "dagger", "round", "takeover_margin", "n", "max_ticks",
    "corridor", "corridor_share", "guide_narrow", "scenario",
}  # fmt: skip
_TRAIN_KEYS = {
    "data", "out", "epochs", "qp_after", "batch", "lr", "lr_schedule", "seed", "collision_weight",
    "dmon_weight", "init", "eval_seeds", "eval_every", "eval_workers", "threads", "point_encoder",
    "dmon_init_scale", "q_residual", "q_scale", "kaiming",
    "no_acceleration_input", "eval_corridor", "eval_corridor_share", "goal_source", "q_base", "q_goal_fade_m",
    "guide_clearance", "guide_narrow",
    "no_gnn", "no_constraint",
}  # fmt: skip
_PATH_KEYS = {"out", "dagger", "init", "data"}  # relative to the work folder


class RecipeError(ValueError):
    """A recipe that cannot be run; the message names the field."""


def load_recipe(path: Path) -> dict[str, Any]:
    try:
        recipe = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise RecipeError(f"{path}: cannot read the recipe ({err})") from None
    if not isinstance(recipe, dict):
        raise RecipeError(f"{path}: a recipe is a mapping")
    unknown = set(recipe) - {"name", "scenario", "work", "output", "stages"}
    missing = {"name", "scenario", "work", "output", "stages"} - set(recipe)
    if unknown or missing:
        raise RecipeError(f"{path}: unknown fields {sorted(unknown)}, missing fields {sorted(missing)}")
    if not isinstance(recipe["stages"], list) or not recipe["stages"]:
        raise RecipeError(f"{path}: 'stages' must be a non-empty list")
    for i, stage in enumerate(recipe["stages"]):
        if not isinstance(stage, dict) or len(stage) != 1 or next(iter(stage)) not in ("collect", "train"):
            raise RecipeError(f"{path}: stages[{i}] must be {{collect: {{...}}}} or {{train: {{...}}}}")
        kind, options = next(iter(stage.items()))
        allowed = _COLLECT_KEYS if kind == "collect" else _TRAIN_KEYS
        bad = set(options) - allowed
        if bad or "out" not in options:
            raise RecipeError(
                f"{path}: stages[{i}].{kind}: unknown options {sorted(bad)} (valid: {sorted(allowed)}),"
                f" and 'out' is required"
            )
    return recipe


def stage_argv(kind: str, options: dict[str, Any], work: Path, scenario: str) -> list[str]:
    """The command line of launch/collect.py or launch/train.py for one stage. A collect stage flies
    the recipe's scenario unless it names its own (`scenario`, relative to the project's root)."""
    options = dict(options)
    if kind == "collect":
        scenario = str(ROOT / options.pop("scenario")) if "scenario" in options else scenario
    argv = ["--scenario", scenario] if kind == "collect" else []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):  # a switch: present or not
            argv += [flag] if value else []
            continue
        values = value if isinstance(value, list) else [value]
        if key in _PATH_KEYS:
            values = [str(work / v) for v in values]
        argv += [flag, *(str(v) for v in values)]
    return argv


def with_ablation(recipe: dict[str, Any], name: str) -> dict[str, Any]:
    """The recipe whose train stages carry ablation `name`, their outputs (and the checkpoints they start
    from) under `ablation-NAME/`, its model beside the recipe's with `-NAME`; data stages unchanged."""
    folder = f"ablation-{name}"
    stages = []
    for stage in recipe["stages"]:
        kind, options = next(iter(stage.items()))
        if kind == "train":
            options = ablated_options(name, options)
            options["out"] = f"{folder}/{options['out']}"
            if "init" in options:
                options["init"] = f"{folder}/{options['init']}"
        stages.append({kind: options})
    output = Path(recipe["output"])
    output = output.with_name(f"{output.stem}-{name}{output.suffix}")
    return {**recipe, "stages": stages, "output": str(output)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launch/reproduce.py", description=__doc__)
    parser.add_argument("recipe", type=Path)
    parser.add_argument(
        "--ablation", choices=sorted(ABLATIONS), help="train the recipe with this ablation's switch"
    )
    args = parser.parse_args(argv)
    try:
        recipe = load_recipe(args.recipe)
        if args.ablation is not None:
            recipe = with_ablation(recipe, args.ablation)
    except (RecipeError, AblationError) as err:
        print(f"reproduce: {err}", file=sys.stderr)
        return 2
    work = ROOT / recipe["work"]
    work.mkdir(parents=True, exist_ok=True)
    last_checkpoint = None
    for i, stage in enumerate(recipe["stages"]):
        kind, options = next(iter(stage.items()))
        suffix = f".{args.ablation}" if args.ablation is not None and kind == "train" else ""
        done = work / f"stage-{i}-{kind}{suffix}.done"
        if kind == "train":
            last_checkpoint = work / options["out"]
        signature = json.dumps({kind: options}, sort_keys=True)
        if done.exists():
            recorded = done.read_text().splitlines()[1:2]
            if recorded and recorded[0] != signature:
                # Its outputs were made by other options: resuming or reusing them would mix the two.
                print(
                    f"reproduce: stage {i} ran with other options than the recipe's now\n"
                    f"  then: {recorded[0]}\n  now:  {signature}\n"
                    f"run the changed recipe in a new `work` folder (or delete {work})",
                    file=sys.stderr,
                )
                return 2
            print(f"reproduce: stage {i} ({kind} -> {options['out']}) already done", flush=True)
            continue
        command = stage_argv(kind, options, work, str(ROOT / recipe["scenario"]))
        print(f"reproduce: stage {i}: launch/{kind}.py {' '.join(command)}", flush=True)
        start = time.perf_counter()
        code = (collect.main if kind == "collect" else train.main)(command)
        if code != 0:
            print(f"reproduce: stage {i} failed (exit {code}); run the same command again to resume")
            return code
        done.write_text(f"{time.perf_counter() - start:.0f} s\n{signature}\n")
    if last_checkpoint is None:
        print("reproduce: the recipe has no train stage, so no model", file=sys.stderr)
        return 2
    output = ROOT / recipe["output"]
    output.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(last_checkpoint, output)
    print(f"reproduce: {recipe['name']}: {output}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
