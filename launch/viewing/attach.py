"""How a process that only watches a run joins it: the Zenoh flags of `comms.session.add_zenoh_args`
without the network-fault flags (`--loss`, `--delay-ms`, ...). Faults are injected by the launcher into
the run's own processes (launch/swarm.py); a monitor, a viewer or a replay sees the traffic as sent.
`ZenohOptions.from_args` reads these flags back, with faults off."""

from __future__ import annotations

import argparse

from comms.session import add_zenoh_args


def add_watcher_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`--connect`, `--listen`, `--config`, `--lease-ms`, `--zenoh-mode`, as every launch script has them."""
    return add_zenoh_args(parser, faults=False)
