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
