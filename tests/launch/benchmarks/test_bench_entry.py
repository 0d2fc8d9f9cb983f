"""launch/bench.py is the one entry point: its sub-commands are modules of launch/benchmarks/ with a
main(argv), and a sub-command's own options reach its parser."""

from __future__ import annotations

import importlib.util

import pytest

from launch import bench


@pytest.mark.parametrize("name", sorted(bench.SUBCOMMANDS))
def test_every_sub_command_is_a_module_of_launch_benchmarks(name: str) -> None:
    module, line = bench.SUBCOMMANDS[name]
    assert module.startswith("launch.benchmarks.") and importlib.util.find_spec(module) is not None
    assert line.startswith(f"{name} ")


def test_a_sub_command_parses_its_own_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        bench.main(["lease", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: launch/bench.py lease") and "--lease-ms" in out


def test_the_sections_help_lists_the_sub_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        bench.main(["--help"])
    out = capsys.readouterr().out
    assert "--only" in out and all(f"  {name} " in out for name in bench.SUBCOMMANDS)
