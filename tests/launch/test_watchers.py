"""Monitors only watch: launch/monitor.py, launch/replay.py and launch/viz.py take the Zenoh flags
(launch/viewing/attach.py) but none of the network-fault flags, which belong to launch/swarm.py."""

from __future__ import annotations

import argparse

import pytest

from comms.faults import FaultConfig, add_fault_args
from comms.session import ZenohOptions, add_zenoh_args
from launch import monitor, replay, swarm, viz
from launch.viewing.attach import add_watcher_args

FAULT_DESTS = sorted(vars(add_fault_args(argparse.ArgumentParser()).parse_args([])))
FAULT_FLAGS = ["--" + dest.replace("_", "-") for dest in FAULT_DESTS]
WATCHERS = {
    "launch/monitor.py": monitor.main,
    "launch/replay.py": replay.parse_args,
    "launch/viz.py": viz.main,
}


def help_of(entry, capsys) -> str:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as exit_:
        entry(["--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


def test_the_fault_flags_are_the_ones_meant() -> None:
    assert {"--loss", "--delay-ms", "--jitter-ms", "--partition", "--fault-seed"} <= set(FAULT_FLAGS)


@pytest.mark.parametrize("script", sorted(WATCHERS))
def test_no_fault_flag_in_a_watchers_help_and_none_accepted(script: str, capsys) -> None:
    text = help_of(WATCHERS[script], capsys)
    assert "--connect" in text and "--config" in text and "--lease-ms" in text
    listed = [flag for flag in FAULT_FLAGS if flag in text.split()]
    assert not listed, f"{script} --help lists {listed}"
    assert "faults (applied at each receiver" not in text
    with pytest.raises(SystemExit) as exit_:
        WATCHERS[script](["--connect", "tcp/127.0.0.1:7447", "--loss", "0.1"])
    assert exit_.value.code == 2 and "unrecognized arguments: --loss" in capsys.readouterr().err


def test_the_launcher_still_takes_them(capsys) -> None:
    text = help_of(swarm.main, capsys)
    assert [flag for flag in FAULT_FLAGS if flag in text] == FAULT_FLAGS


def test_the_watchers_flags_are_the_zenoh_flags_without_the_faults() -> None:
    """The watchers take add_zenoh_args' flags with the same names and defaults, faults left out."""
    zenoh_flags = vars(add_zenoh_args(argparse.ArgumentParser()).parse_args([]))
    watcher = add_watcher_args(argparse.ArgumentParser())
    assert vars(watcher.parse_args([])) == {k: v for k, v in zenoh_flags.items() if k not in FAULT_DESTS}
    argv = ["--connect", "tcp/127.0.0.1:7447", "--lease-ms", "2000", "--zenoh-mode", "client"]
    opts = ZenohOptions.from_args(watcher.parse_args(argv))
    assert opts == ZenohOptions(connect=["tcp/127.0.0.1:7447"], lease_ms=2000, mode="client")
    assert opts.faults == FaultConfig()
