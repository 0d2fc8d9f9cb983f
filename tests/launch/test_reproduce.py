"""launch/reproduce.py: recipes are validated before anything runs, and stages become the command
lines of launch/collect.py and launch/train.py."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from launch.reproduce import RecipeError, load_recipe, main, stage_argv

ROOT = Path(__file__).resolve().parents[2]


def test_the_shipped_recipes_are_valid():
    recipes = sorted((ROOT / "models").glob("*.recipe.yaml"))
    for path in recipes:
        recipe = load_recipe(path)
        assert (ROOT / recipe["scenario"]).is_file()
        for stage in recipe["stages"]:  # a collect stage's own scene too
            if "scenario" in stage.get("collect", {}):
                assert (ROOT / stage["collect"]["scenario"]).is_file()


def test_a_stage_becomes_a_command_line(tmp_path):
    argv = stage_argv(
        "train",
        {"data": ["r0", "r1"], "out": "m.pt", "epochs": 3, "q_residual": True, "kaiming": False},
        tmp_path,
        "s.yaml",
    )
    assert argv == ["--data", str(tmp_path / "r0"), str(tmp_path / "r1"), "--out", str(tmp_path / "m.pt"),
                    "--epochs", "3", "--q-residual"]  # fmt: skip
    collect = stage_argv("collect", {"seeds": "1-2", "out": "r0"}, tmp_path, "s.yaml")
    assert collect[:2] == ["--scenario", "s.yaml"] and "--seeds" in collect
    own = stage_argv(
        "collect", {"seeds": "1", "out": "c0", "scenario": "scenarios/c.yaml"}, tmp_path, "s.yaml"
    )
    assert own[:2] == ["--scenario", str(ROOT / "scenarios" / "c.yaml")] and own.count("--scenario") == 1


@pytest.mark.parametrize(
    "text, message",
    [
        ("name: x\n", "missing fields"),
        ("name: x\nscenario: s\nwork: w\noutput: o\nstages: []\n", "non-empty list"),
        ("name: x\nscenario: s\nwork: w\noutput: o\nstages: [{fly: {}}]\n", "stages[0]"),
        ("name: x\nscenario: s\nwork: w\noutput: o\nstages: [{train: {out: m, epoch: 3}}]\n", "epoch"),
    ],
)
def test_bad_recipes_are_refused_naming_the_field(tmp_path, capsys, text, message):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    with pytest.raises(RecipeError, match=re.escape(message)):
        load_recipe(path)
    assert main([str(path)]) == 2 and message in capsys.readouterr().err


def test_a_finished_stage_is_skipped_only_while_the_recipe_still_says_the_same(tmp_path, capsys):
    work, output = tmp_path / "work", tmp_path / "out" / "m.pt"
    stage = {"out": "m.pt", "epochs": 3}
    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        f"name: x\nscenario: scenarios/forest-d10-n8.yaml\nwork: {work}\noutput: {output}\n"
        "stages: [{train: {out: m.pt, epochs: 3}}]\n"
    )
    work.mkdir()
    (work / "m.pt").write_bytes(b"weights")
    done = work / "stage-0-train.done"
    done.write_text(f"12 s\n{json.dumps({'train': {**stage, 'epochs': 2}}, sort_keys=True)}\n")
    assert main([str(recipe)]) == 2
    assert "other options" in capsys.readouterr().err and not output.exists()
    done.write_text(f"12 s\n{json.dumps({'train': stage}, sort_keys=True)}\n")
    assert main([str(recipe)]) == 0
    assert "already done" in capsys.readouterr().out and output.read_bytes() == b"weights"


def test_an_ablation_shares_the_data_and_writes_its_own_models():
    from launch.reproduce import with_ablation

    base = load_recipe(ROOT / "models" / "forest-d10-n8.recipe.yaml")
    recipe = with_ablation(base, "no_gnn")
    assert recipe["output"] == "data/models/forest-d10-n8-no_gnn.pt"
    for before, after in zip(base["stages"], recipe["stages"], strict=True):
        (kind, old), (_, new) = next(iter(before.items())), next(iter(after.items()))
        if kind == "collect":
            assert new == old  # the same data set
        else:
            assert new["no_gnn"] is True and new["data"] == old["data"]
            assert new["out"] == f"ablation-no_gnn/{old['out']}"
            assert new.get("init") == (f"ablation-no_gnn/{old['init']}" if "init" in old else None)


@pytest.mark.parametrize("name", ["no_gnn", "no_opt", "pointnetpp", "with_dmon"])
def test_each_ablation_trains_a_network_that_passes_its_check(name):
    """Through the real command line: the recipe's train stage with the switch, parsed by train.py,
    gives a PolicyConfig that the study accepts under that name (and the recipe's own does not)."""
    from agent.policy.ablations import ABLATIONS
    from launch import train
    from launch.reproduce import with_ablation

    base = load_recipe(ROOT / "models" / "forest-d10-n8.recipe.yaml")
    meta = {"v_max": [2.0] * 3, "a_max": [5.0] * 3, "horizon": 3.0, "sensing_range": 5.0}

    def config_of(recipe):
        options = next(o for s in recipe["stages"] for k, o in s.items() if k == "train")
        args = train.build_parser().parse_args(stage_argv("train", options, Path("w"), "s.yaml"))
        return train.policy_config_from_args(args, meta)

    assert ABLATIONS[name].check(config_of(with_ablation(base, name)))
    assert not ABLATIONS[name].check(config_of(base))


def test_an_ablation_the_recipe_already_is_is_refused(capsys):
    assert main([str(ROOT / "models" / "forest-d10-n8.recipe.yaml"), "--ablation", "no_dmon"]) == 2
    assert "its own model is the 'no_dmon' row" in capsys.readouterr().err
