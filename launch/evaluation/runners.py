"""Where a study's missions fly: a local process pool (the default), a Ray cluster (`--ray ADDRESS`), or
one at a time through the real processes (`--distributed`: launch/swarm.py in sim time, Zenoh and all).

Each runner takes the study's jobs and yields one CSV row per mission as it ends, in any order, so
the study (study.py) writes each row the moment it exists (a study stopped early keeps what it flew).
"""

from __future__ import annotations

import json
import multiprocessing
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from launch.evaluation.inprocess import run_inprocess
from launch.paths import ROOT
from world.scenarios import ExpandedScenario, expand, scenario_to_dict

Row = dict[str, Any]
# (mission, its expanded world, the world's result dict) -> the CSV row: study.py's mission_row.
RowOf = Callable[[Any, ExpandedScenario, dict[str, Any]], Row]


class MissionError(RuntimeError):
    """A mission raised while flying; the message names the mission."""


@dataclass(frozen=True)
class Job:
    """One mission and what flies it: `make(agent_id)` builds a planner in process; `swarm_flags` are
    the same planner's launch/swarm.py flags, every setting written out (for --distributed)."""

    mission: Any  # study.py Mission
    make: Callable[[int], Any]
    swarm_flags: tuple[str, ...]
    row_of: RowOf
    describe: str


def fly_in_process(job: Job) -> Row:
    mission = job.mission
    try:
        expanded = expand(mission.scenario, seed=mission.seed)
        return job.row_of(mission, expanded, run_inprocess(expanded, job.make))
    except Exception as err:  # a pool worker's traceback is lost: name the mission in the message
        raise MissionError(f"mission {job.describe}: {type(err).__name__}: {err}") from None


def run_serial(jobs: Sequence[Job]) -> Iterator[Row]:
    for job in jobs:
        yield fly_in_process(job)


def run_pool(jobs: Sequence[Job], workers: int) -> Iterator[Row]:
    """Spawned, not forked: a fork of a process whose torch has started its thread pools can hang."""
    if workers <= 1 or len(jobs) <= 1:
        yield from run_serial(jobs)
        return
    with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        yield from pool.imap_unordered(fly_in_process, jobs)


def run_ray(jobs: Sequence[Job], address: str) -> Iterator[Row]:
    """Each mission a Ray task (one CPU); `address` as ray.init takes it ('auto' for a running cluster,
    'local' to start one here, or ray://HOST:PORT). The nodes need this project installed (`make
    setup`): the tasks import it, they are not shipped its code."""
    try:
        import ray
    except ImportError:
        raise MissionError(
            "--ray needs the optional Ray extra: .venv/bin/pip install -e '.[cluster]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 log_to_driver=False)  # fmt: skip
    try:
        remote = ray.remote(num_cpus=1)(fly_in_process)
        pending = [remote.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def run_distributed(jobs: Sequence[Job], work: Path) -> Iterator[Row]:
    """Each mission through launch/swarm.py --sim-time, one at a time (a mission is already N + 2
    processes): the condition's scenario is written to `work`/scenarios, the run goes under `work`/runs,
    and the row comes from the run's result.json."""
    for job in jobs:
        yield fly_distributed(job, work)


def fly_distributed(job: Job, work: Path) -> Row:
    mission = job.mission
    stem = f"{mission.scenario.name}-n{mission.condition.n_agents}-d{mission.condition.density:g}"
    scenario_file = work / "scenarios" / f"{stem}.yaml"
    scenario_file.parent.mkdir(parents=True, exist_ok=True)
    scenario_file.write_text(yaml.safe_dump(scenario_to_dict(mission.scenario), sort_keys=False))
    run_out = work / "runs" / f"{stem}-{mission.planner}-seed{mission.seed}"
    argv = [
        sys.executable, str(ROOT / "launch" / "swarm.py"), "--scenario", str(scenario_file),
        "--seed", str(mission.seed), "--sim-time", "--no-record", "--quiet", "--out", str(run_out),
        *job.swarm_flags,
    ]  # fmt: skip
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    results = sorted(run_out.glob("*/result.json"))
    if not results:
        tail = (done.stdout + done.stderr).strip().splitlines()[-5:]
        raise MissionError(
            f"mission {job.describe}: swarm.py exited {done.returncode} without a result.json; its last"
            f" lines: {' | '.join(tail)}"
        )
    result = json.loads(results[-1].read_text())
    if not result["measurements"].get("plan_ms"):  # no plan was made (every agent lost before its first)
        result["measurements"]["plan_ms"] = {"p50": float("nan"), "p99": float("nan")}
    expanded = expand(mission.scenario, seed=mission.seed)
    return job.row_of(mission, expanded, result)
