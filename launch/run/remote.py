"""Agents on other hosts (--remote-agents [NAME=]IDS): their specs, the host files the launcher writes
for them (RUN/hosts/NAME.json), the wait for their presence before tick 0, and result.json's `hosts`."""

from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from comms import keys
from comms.bus import Bus
from comms.ranges import format_ranges, parse_ranges
from comms.security import HOSTS_DIR, HostCredentials, RunSecurity, check_host_name, host_user
from comms.session import Router

# Wall seconds the launcher waits for remote agents' presence before it gives up (--remote-timeout):
# long enough to copy a host file and start launch/host.py by hand.
REMOTE_TIMEOUT_S = 120.0
LOCAL_HOST = "local"  # the launcher's own host, in result.json's `hosts`

# Host name -> the agent ids it runs.
RemoteHosts = Mapping[str, tuple[int, ...]]


@dataclass(frozen=True)
class RemoteSpec:
    """--remote-agents [NAME=]IDS: agents that run on another host, behind its own router."""

    name: str | None
    agents: tuple[int, ...]

    @classmethod
    def parse(cls, text: str) -> RemoteSpec:
        name, eq, ids = text.rpartition("=")
        try:
            spec = cls(check_host_name(name) if eq else None, parse_ranges(ids, "agent ids"))
        except ValueError as err:
            raise argparse.ArgumentTypeError(
                f"--remote-agents expects [NAME=]IDS (e.g. 8-15 or gpu1=8-15): {err}"
            ) from None
        if spec.name == LOCAL_HOST:
            raise argparse.ArgumentTypeError(f"--remote-agents: {LOCAL_HOST!r} names this host")
        return spec


def remote_hosts(specs: list[RemoteSpec], n: int) -> dict[str, tuple[int, ...]]:
    """Host name -> agent ids (unnamed hosts are remote-1, remote-2, ...); ValueError naming the clash."""
    hosts: dict[str, tuple[int, ...]] = {}
    owner: dict[int, str] = {}
    for k, spec in enumerate(specs, start=1):
        name = spec.name or f"remote-{k}"
        if name in hosts:
            raise ValueError(f"--remote-agents names host {name!r} twice")
        for agent in spec.agents:
            if agent >= n:
                raise ValueError(f"--remote-agents names agent {agent}: there are only agents 0..{n - 1}")
            if agent in owner:
                raise ValueError(
                    f"--remote-agents gives agent {agent} to two hosts: {owner[agent]!r} and {name!r}"
                )
            owner[agent] = name
        hosts[name] = spec.agents
    return hosts


def write_host_files(
    run_dir: Path, router: Router, security: RunSecurity | None, remote: RemoteHosts, run: dict[str, Any]
) -> dict[str, Path]:
    """RUN/hosts/<name>.json per remote host (0600): all that host needs (comms/security.py
    HostCredentials: `run`, the run's settings, the planner's as agent flags among them), and the command
    to run there, printed."""
    files: dict[str, Path] = {}
    if not remote:
        return files
    if router.endpoint.split("/", 1)[-1].startswith(("127.", "localhost", "[::1]")):
        print(
            f"swarm: the router listens on loopback ({router.endpoint}): only hosts on this machine reach"
            " it (--listen tcp/0.0.0.0:7447 for other machines)"
        )
    for name, ids in remote.items():
        if security is not None:
            creds = security.host_credentials(name, router.endpoint, router.zid, run)
        else:
            creds = HostCredentials(name, ids, router.endpoint, router.zid, None, {}, run)
        path = creds.write(run_dir / HOSTS_DIR / f"{name}.json")
        files[name] = path
        print(
            f"swarm: remote host {name!r}: agents {format_ranges(ids)}: copy {path} there and run"
            f" python launch/host.py --connect {router.endpoint} --agents {format_ranges(ids)}"
            f" --credentials {path.name}"
        )
    return files


def wait_for_remote(
    bus: Bus,
    world: Any,
    remote: RemoteHosts,
    timeout_s: float,
    quiet: bool,
    host_files: dict[str, Path],
    interrupted: threading.Event,
) -> bool:
    """Until every remote agent's presence is seen (True), or `timeout_s` (--remote-timeout), the world's
    death or Ctrl-C (False, with an error naming the hosts still missing)."""
    bus.watch_presence(keys.ALL_PRESENCE)
    deadline = time.monotonic() + timeout_s
    missing: dict[str, set[int]] = {}
    last_print = 0.0
    while not interrupted.is_set() and world.alive():
        present = keys.agent_ids(bus.alive())
        missing = {h: set(ids) - present for h, ids in remote.items() if set(ids) - present}
        if not missing:
            where = ", ".join(f"{h}: {format_ranges(ids)}" for h, ids in remote.items())
            print(f"swarm: remote agents present ({where})")
            return True
        now = time.monotonic()
        if now > deadline:
            break
        if not quiet and now - last_print > 5.0:
            waited = now - deadline + timeout_s
            print(f"swarm: waiting for remote agents ({waited:.0f} s of {timeout_s:g})")
            last_print = now
        time.sleep(0.05)
    if interrupted.is_set():
        return False
    if not world.alive():
        print(
            f"swarm: the world exited with {world.exit_code} while waiting for the remote agents",
            file=sys.stderr,
        )
        return False
    for host, ids in missing.items():
        print(
            f"swarm: remote host {host!r}: agents {format_ranges(ids)} not present after"
            f" {timeout_s:g} s: run python launch/host.py --connect ENDPOINT --agents"
            f" {format_ranges(remote[host])} --credentials {host_files[host].name} on that host"
            f" (its host file: {host_files[host]})",
            file=sys.stderr,
        )
    return False


def hosts_entry(
    remote: RemoteHosts, n: int, insecure: bool, host_files: dict[str, Path] | None = None
) -> dict:
    """result.json's `hosts`: which host ran which agents (the launcher's own host is 'local')."""
    remote_ids = {k for ids in remote.values() for k in ids}
    local = [k for k in range(n) if k not in remote_ids]
    hosts = {LOCAL_HOST: {"hostname": socket.gethostname(), "agents": local}}
    for name, ids in remote.items():
        hosts[name] = {"agents": list(ids), "router_user": None if insecure else host_user(name)}
        if host_files and name in host_files:
            hosts[name]["host_file"] = str(host_files[name].relative_to(host_files[name].parents[1]))
    return hosts
