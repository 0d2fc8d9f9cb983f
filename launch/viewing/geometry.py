"""A run's geometry for the 3D view: the drone radius d (the size of the goal markers) and the
communication radius R (the sensing range, which is also the GNN's neighbour radius: the edges of the
drawn communication graph).

Where they come from, first found first: the flags (`--radius`, `--comm-radius`); a recording's own run
metadata (`radius`, `sensing_range`: the launcher writes them, launch/run/results.py run_metadata); the
scenario file (`--scenario`, else the one the recording's metadata names as `scenario_file`); for a live
view with none of these, the defaults. A recording that holds neither the values nor a scenario file
that loads (one written by `python -m comms.recorder`, which knows no scenario, or an older one) is an
error that names the flags to give.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from launch.paths import ROOT

DEFAULT_RADIUS_M = 0.15  # the kinematic drone's d, when neither the run nor a scenario says


class GeometryError(ValueError):
    """The geometry of a recorded run cannot be found, or the scenario file named for it does not load."""


def run_geometry(
    run_info: Mapping[str, Any] | None = None,
    scenario: str | Path | None = None,
    radius: float | None = None,
    comm_radius: float | None = None,
) -> tuple[float, float, str]:
    """(d, R, where R came from). `run_info`: a recording's run metadata (None for a live view);
    `scenario`, `radius`, `comm_radius`: the flags, None where not given. GeometryError as the module
    says."""
    from world.scenarios import Sensing

    recorded = run_info is not None
    info = dict(run_info or {})
    named_by = "--scenario"
    if scenario is None and info.get("scenario_file"):
        scenario, named_by = str(info["scenario_file"]), "the recording's run metadata"
    missing = [
        flag
        for flag, value, field in (
            ("--comm-radius", comm_radius, "sensing_range"),
            ("--radius", radius, "radius"),
        )
        if value is None and field not in info
    ]
    loaded = _load_scenario(scenario, named_by) if scenario is not None and missing else None
    if recorded and missing and loaded is None:
        raise GeometryError(
            "the recording names neither the run's scenario file nor its sensing range and drone radius"
            " (its run metadata has no scenario_file, sensing_range, radius: a recording of"
            " `python -m comms.recorder`, or an older one): give --scenario FILE, or " + " and ".join(missing)
        )
    source = "given"
    if comm_radius is None:
        if "sensing_range" in info:
            comm_radius, source = float(info["sensing_range"]), "the recording"
        elif loaded is not None:
            comm_radius, source = float(loaded.sensing.range), f"scenario {loaded.name}"
        else:
            comm_radius, source = float(Sensing().range), "the default sensing range"
    if radius is None:
        if "radius" in info:
            radius = float(info["radius"])
        elif loaded is not None:
            radius = float(loaded.limits.radius)
        else:
            radius = DEFAULT_RADIUS_M
    return float(radius), float(comm_radius), source


def _load_scenario(scenario: str | Path, named_by: str) -> Any:
    """The scenario at `scenario` (as given, else relative to the project: a recording names its file
    relative to the project), or GeometryError naming the file, who named it and why it does not load."""
    from world.scenarios import ScenarioError, load_scenario

    path = Path(scenario)
    candidates = [path] if path.is_absolute() else [path, ROOT / path]
    for candidate in candidates:
        if candidate.is_file():
            try:
                return load_scenario(candidate)
            except (ScenarioError, OSError) as err:
                raise GeometryError(
                    f"scenario file {candidate} (from {named_by}) does not load: {err}"
                ) from None
    raise GeometryError(
        f"scenario file {scenario} (from {named_by}) is not there"
        + ("" if path.is_absolute() else f" (looked in the current folder and in {ROOT})")
        + ": give --scenario FILE, or --comm-radius R and --radius D"
    )
