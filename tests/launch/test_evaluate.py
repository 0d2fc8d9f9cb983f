"""launch/evaluate.py: the ladder's first rung (the expert's labels through the projection) and seeds
flown in parallel processes giving the same rows as one process."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.planners import DroneConfig
from agent.planners.settings import PlannerSettings, resolve
from launch.collect import DEFAULT_SCENARIO
from launch.evaluation.missions import collision_kinds, evaluate, with_density
from world.scenarios import expand, load_scenario

ROOT = Path(__file__).resolve().parents[2]
DRONE = DroneConfig.from_scenario(load_scenario(DEFAULT_SCENARIO))


def sim_time(planner: str, **given) -> PlannerSettings:
    """The settings evaluate.py resolves for these flags (in process is sim time)."""
    return resolve(DRONE, sim_time=True, planner=planner, **given)


def test_the_expert_through_the_projection_flies_and_reports_as_itself():
    report = evaluate(str(DEFAULT_SCENARIO), [1], sim_time("expert-projected"), timeout_s=1.0, quiet=True)
    row = report["seeds"][0]
    assert report["planner"] == "expert-projected" and row["collisions"] == 0
    assert sum(row["plan_statuses"].values()) == 8 * 15  # 8 drones, 15 ticks, one plan each


def test_collisions_are_told_apart_by_what_was_hit():
    obstacles = expand(load_scenario(DEFAULT_SCENARIO), seed=200).obstacles
    static = next(i for i, ob in enumerate(obstacles) if not ob.is_dynamic)
    moving = next(i for i, ob in enumerate(obstacles) if ob.is_dynamic)
    hits = [f"obstacle:{static}", f"obstacle:{moving}", f"obstacle:{moving}", "agent:3"]
    assert collision_kinds(hits, list(obstacles)) == {"static": 1, "dynamic": 2, "agent": 1}


def test_the_corridor_is_reported_with_the_planner():
    flown = sim_time("direct", corridor="0.4", corridor_share=1.0)
    report = evaluate(str(DEFAULT_SCENARIO), [1], flown, timeout_s=0.5, quiet=True)
    assert report["corridor"] == {"clearance_m": 0.4, "max_planes": 24, "share": 1.0}
    assert set(report["summary"]["collision_kinds"]) == {"static", "dynamic", "agent"}


@pytest.mark.slow
def test_parallel_seeds_give_the_rows_of_one_process():
    kwargs = dict(timeout_s=0.5, quiet=True)
    serial = evaluate(str(DEFAULT_SCENARIO), [1, 2], sim_time("direct"), **kwargs)
    parallel = evaluate(str(DEFAULT_SCENARIO), [1, 2], sim_time("direct"), workers=2, **kwargs)
    drop = ("wall_s", "replan_ms_p50", "replan_ms_p99")
    assert [{k: v for k, v in r.items() if k not in drop} for r in serial["seeds"]] == [
        {k: v for k, v in r.items() if k not in drop} for r in parallel["seeds"]
    ]


@pytest.mark.slow
def test_a_failure_is_drawn_with_its_saliency(tmp_path, capsys):
    from agent.policy.checkpoint import save_checkpoint
    from agent.policy.config import default_config
    from agent.policy.model import PolicyNet
    from launch.saliency_failure import main

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    checkpoint = tmp_path / "untrained.pt"
    save_checkpoint(checkpoint, PolicyNet(default_config()))  # flies into the first trunk in its way
    out = tmp_path / "failure.png"
    # Without the default scan corridor, so that it does hit the trunk.
    assert main(["--checkpoint", str(checkpoint), "--seed", "1", "--corridor", "off", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "of the saliency" in capsys.readouterr().out


def test_a_density_override_changes_the_forest_and_is_reported():
    base = load_scenario(DEFAULT_SCENARIO)
    sparse, dense = with_density(base, 0.02), with_density(base, 0.2)
    assert (
        len(expand(sparse, seed=3).obstacles)
        < len(expand(base, seed=3).obstacles)
        < len(expand(dense, seed=3).obstacles)
    )
    report = evaluate(str(DEFAULT_SCENARIO), [1], sim_time("direct"), timeout_s=0.3, quiet=True, density=0.02)
    assert report["density"] == 0.02
    with pytest.raises(ValueError, match="fraction"):
        with_density(base, 1.5)
    with pytest.raises(ValueError, match="has none"):
        with_density(load_scenario(ROOT / "scenarios" / "empty-crossing.yaml"), 0.1)


@pytest.mark.slow
def test_the_pillar_scene_is_drawn_for_two_models(tmp_path, capsys):
    """launch/saliency_pillar.py with the shipped model in both panels: both drones sense the pillar and
    each other at the drawn tick, and the shares it prints are of real returns."""
    from launch.saliency_pillar import main

    shipped = ROOT / "models" / "forest-d10-n8.pt"
    out = tmp_path / "pillar.png"
    argv = ["--model", f"a={shipped}", "--model", f"b={shipped}", "--corridor", "0.3"]
    assert main([*argv, "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    lines = [line for line in capsys.readouterr().out.splitlines() if "saliency mean" in line]
    assert len(lines) == 4  # two models x two drones
    assert lines[:2] == [line.replace("saliency_pillar: b", "saliency_pillar: a") for line in lines[2:]]
    assert main(["--model", f"a={tmp_path / 'absent.pt'}", "--out", str(out)]) == 2
