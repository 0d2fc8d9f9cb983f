"""How a process that only watches a run joins it: the Zenoh flags of `comms.session.add_zenoh_args`
without the network-fault flags (`--loss`, `--delay-ms`, ...). Faults are injected by the launcher into
the run's own processes (launch/swarm.py); a monitor, a viewer or a replay sees the traffic as sent.
`ZenohOptions.from_args` reads these flags back, with faults off."""

from __future__ import annotations

import argparse

from comms.session import DEFAULT_LEASE_MS, LOOPBACK_ANY_PORT, MODES


def add_watcher_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`--connect`, `--listen`, `--config`, `--lease-ms`, `--zenoh-mode`, as `add_zenoh_args` defines them
    (tests/launch/test_watchers.py holds the two to the same names and defaults)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint this process listens on (repeatable; default {LOOPBACK_ANY_PORT}: loopback only)",
    )
    g.add_argument(
        "--config",
        dest="zenoh_config",
        metavar="FILE",
        help="Zenoh JSON5 config file (e.g. a run's monitor.json5: endpoint, mode and credentials);"
        " the flags given override it",
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        help=f"Zenoh link lease in ms: a hung peer is declared gone after it (default {DEFAULT_LEASE_MS})",
    )
    g.add_argument(
        "--zenoh-mode",
        choices=MODES,
        default=None,
        help="Zenoh session mode (default: the --config file's, else peer)",
    )
    return parser
