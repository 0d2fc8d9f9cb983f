"""Zenoh session configuration: the flags every launch script shares, a loopback router, and sessions.

A run is one `Router` on a loopback TCP port plus sessions connected to it, with multicast scouting off,
so two runs on one host never see each other. A secured run (the default of launch/swarm.py; see
comms/security.py) gives the router a credentials dictionary and an ACL, and every process connects as a
*client* with its own credentials (a `--config` file), so that all traffic crosses the router's ACL.
An `--insecure` run uses peers: they learn of each other through the router (gossip) and then talk
directly over loopback. Only `comms/` imports zenoh.
"""

from __future__ import annotations

import argparse
import atexit
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import zenoh

from comms.faults import FaultConfig, add_fault_args, faults_from_args

log = logging.getLogger(__name__)

# Link lease: how long a silent link lives before Zenoh declares the peer gone (and drops its
# liveliness tokens). A SIGKILLed process closes its sockets, so it vanishes within milliseconds
# whatever the lease; the lease bounds the case of a hung process or a dead link. 1000 ms was the
# shortest lease with no false expiries with 20 loaded processes on a 2-core machine
# (docs/architecture.md, "Presence and the lease").
DEFAULT_LEASE_MS = 1000
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
MODES = ("peer", "client")


@dataclass
class ZenohOptions:
    """How a process joins the run's Zenoh network (the shared `--connect/--listen/--config/--lease-ms`)."""

    connect: list[str] = field(default_factory=list)  # router endpoint(s), e.g. "tcp/127.0.0.1:7447"
    listen: list[str] = field(default_factory=lambda: [LOOPBACK_ANY_PORT])
    config_path: str | None = None  # a Zenoh JSON5 file for anything else (credentials, TLS, buffers, ...)
    lease_ms: int = DEFAULT_LEASE_MS
    # "client" relays everything through the router (one link per process); None: the config file's
    # mode, else "peer".
    mode: str | None = None
    # Delay and loss applied by this process's Bus to what it receives (comms/faults.py); off by default.
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.faults, FaultConfig):
            raise ValueError(f"faults must be a comms.faults.FaultConfig, got {self.faults!r}")
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if isinstance(self.lease_ms, bool) or not isinstance(self.lease_ms, int) or self.lease_ms < 100:
            raise ValueError(f"lease_ms must be an int >= 100, got {self.lease_ms!r}")
        self.connect = list(self.connect)
        self.listen = list(self.listen)

    @classmethod
    def from_args(cls, ns: argparse.Namespace) -> ZenohOptions:
        """Build from the namespace of a parser that went through `add_zenoh_args`."""

        def as_list(value: Any) -> list[str]:
            # A script with its own single-valued flag of the same name gives a str, not a list.
            return [value] if isinstance(value, str) else list(value or [])

        listen = as_list(getattr(ns, "listen", None))
        return cls(
            connect=as_list(getattr(ns, "connect", None)),
            listen=listen or [LOOPBACK_ANY_PORT],
            config_path=getattr(ns, "zenoh_config", None),
            lease_ms=getattr(ns, "lease_ms", DEFAULT_LEASE_MS),
            mode=getattr(ns, "zenoh_mode", None),
            faults=faults_from_args(ns),
        )

    def to_argv(self) -> list[str]:
        """The same options as command-line flags, for a launcher starting child processes."""
        argv: list[str] = []
        for e in self.connect:
            argv += ["--connect", e]
        for e in self.listen:
            argv += ["--listen", e]
        if self.config_path:
            argv += ["--config", self.config_path]
        argv += ["--lease-ms", str(self.lease_ms)]
        if self.mode is not None:
            argv += ["--zenoh-mode", self.mode]
        return argv + self.faults.to_argv()

    def connected_to(self, endpoint: str) -> ZenohOptions:
        """A copy connecting to `endpoint` (typically `Router.endpoint`)."""
        return replace(self, connect=[endpoint])

    def to_config(self, name: str | None = None) -> zenoh.Config:
        """The zenoh.Config of a session with these options (the config file's, flags on top)."""
        conf = _base_config(self.config_path)
        mode = self.mode or _file_mode(conf)
        _insert(conf, "mode", mode)
        if self.connect or not self.config_path:
            _insert(conf, "connect/endpoints", self.connect)  # else the file's endpoints stand
        # A client does not listen: it reaches everything through its router.
        _insert(conf, "listen/endpoints", self.listen if mode == "peer" else [])
        _insert(conf, "transport/link/tx/lease", self.lease_ms)
        if name:
            _insert(conf, "metadata", {"name": name})  # shown in the admin space, handy when debugging
        return conf

    def endpoints(self) -> list[str]:
        """Where these options connect: `connect`, else the config file's `connect/endpoints`."""
        if self.connect or not self.config_path:
            return list(self.connect)
        conf = _base_config(self.config_path)
        found = json.loads(conf.get_json("connect/endpoints"))
        if isinstance(found, dict):  # per-mode lists: {router: [...], peer: [...], client: [...]}
            found = found.get(self.mode or _file_mode(conf)) or []
        return [str(e) for e in found or []]

    def require_endpoints(self) -> list[str]:
        """`endpoints()` for a tool that must attach to a running swarm: a ValueError that says how
        (the flags swarm.py prints) when there is none or the config file cannot be read."""
        try:
            found = self.endpoints()
        except OSError as err:
            raise ValueError(str(err)) from err
        if not found:
            raise ValueError(
                "--config RUN/monitor.json5 (a secured run) or --connect ENDPOINT is required"
                " (swarm.py prints both)"
            )
        return found

    def user(self) -> str | None:
        """The `usrpwd` user of the config file, if it names one."""
        if not self.config_path:
            return None
        return json.loads(_base_config(self.config_path).get_json("transport/auth/usrpwd/user"))


def add_zenoh_args(parser: argparse.ArgumentParser, faults: bool = True) -> argparse.ArgumentParser:
    """Add the Zenoh flags every launch script shares; read them back with `ZenohOptions.from_args`.
    faults=False leaves out the network-fault flags (a process that only watches a run)."""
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
    if faults:
        add_fault_args(parser)
    return parser


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def _file_mode(conf: zenoh.Config) -> str:
    mode = json.loads(conf.get_json("mode")) or "peer"  # null: the file (if any) names none
    if mode not in MODES:
        raise ValueError(f"a session's mode must be one of {MODES}, the config file says {mode!r}")
    return mode


def _base_config(config_path: str | None) -> zenoh.Config:
    if config_path and not Path(config_path).is_file():
        raise FileNotFoundError(f"Zenoh config file {config_path} does not exist")
    try:
        conf = zenoh.Config.from_file(config_path) if config_path else zenoh.Config()
    except zenoh.ZError as err:
        raise ValueError(f"Zenoh config file {config_path} cannot be loaded: {err}") from None
    # Multicast scouting would find other runs (and other people's Zenoh) on the LAN; off unless a
    # config file asks for it explicitly.
    if json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        _insert(conf, "scouting/multicast/enabled", False)
    return conf


def open_session(opts: ZenohOptions, name: str | None = None) -> zenoh.Session:
    """Open a peer (or client) session with `opts`. The caller closes it.

    Raises ConnectionError (naming the endpoint, the user and the config file) when a client cannot
    connect: no router there, or credentials it refuses (a run's credentials die with its router)."""
    conf = opts.to_config(name)
    mode = json.loads(conf.get_json("mode"))
    if not opts.endpoints():
        log.warning("no --connect endpoint: the Zenoh session only sees itself (multicast scouting is off)")
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        if mode != "client":
            raise
        user = opts.user()
        who = f"as user {user!r} (credentials from {opts.config_path})" if user else "without credentials"
        raise ConnectionError(
            f"cannot connect to the router at {', '.join(opts.endpoints()) or '(no endpoint)'} {who}: "
            "is the run still going, and are these its credentials? A secured run's router refuses "
            f"unknown users and wrong passwords. (zenoh: {str(err).split(' at ')[0]})"
        ) from None


class Router:
    """A Zenoh router inside this Python process, on loopback; peers connect to `.endpoint`.

    `listen` defaults to port 0: the OS picks a free port and the real locator is read back from the
    router's admin space, so concurrent runs never fight over a port.

    `connect` (several hosts, launch/host.py): the run's router, which this router joins (one router per
    host; Zenoh routes key expressions and liveliness tokens between connected routers). Opening fails
    (ConnectionError) when that router cannot be reached or refuses this router's credentials
    (`settings` with `transport/auth/usrpwd/{user,password}`) within `connect_timeout_s`.
    """

    def __init__(
        self,
        listen: str = LOOPBACK_ANY_PORT,
        lease_ms: int = DEFAULT_LEASE_MS,
        config_path: str | None = None,
        settings: Mapping[str, Any] | None = None,
        connect: Sequence[str] | None = None,
        connect_timeout_s: float = 10.0,
    ) -> None:
        """`settings`: further config keys (`"a/b/c": value`), e.g. `RunSecurity.router_settings()`."""
        conf = _base_config(config_path)
        _insert(conf, "mode", "router")
        _insert(conf, "listen/endpoints", [listen])
        if connect:
            _insert(conf, "connect/endpoints", list(connect))
            # A router's default is to retry in the background for ever: a host launcher must know at
            # once that it is not part of the run (wrong endpoint, dead run, refused credentials).
            _insert(conf, "connect/exit_on_failure", True)
            _insert(conf, "connect/timeout_ms", int(connect_timeout_s * 1000))
        _insert(conf, "transport/link/tx/lease", lease_ms)
        # Routers wait `scouting/delay` (500 ms) on open for scouting replies; with multicast off
        # there are none to wait for.
        _insert(conf, "scouting/delay", 0)
        # Read-only admin space: where the bound locator (the real port) is found.
        _insert(conf, "adminspace/enabled", True)
        _insert(conf, "adminspace/permissions", {"read": True, "write": False})
        for key, value in (settings or {}).items():
            _insert(conf, key, value)
        try:
            self.session: zenoh.Session = zenoh.open(conf)
        except zenoh.ZError as err:
            if not connect:
                raise
            user = (settings or {}).get("transport/auth/usrpwd/user")
            who = f"as user {user!r}" if user else "without credentials"
            raise ConnectionError(
                f"this host's router cannot join the run's router at {', '.join(connect)} {who} within"
                f" {connect_timeout_s:g} s: is the run still going, is its router listening on an address"
                " this host reaches, and is this the run's host file? (A secured run's router refuses"
                f" unknown users and wrong passwords.) (zenoh: {str(err).split(' at ')[0]})"
            ) from None
        try:
            self.endpoint: str = self._bound_endpoint(listen)
        except BaseException:
            self.session.close()
            raise
        log.info("zenoh router listening on %s", self.endpoint)
        atexit.register(self.close)

    def _bound_endpoint(self, listen: str) -> str:
        zid = str(self.session.zid())
        for reply in self.session.get(f"@/{zid}/router", timeout=5.0):
            if reply.ok is None:
                continue
            locators = json.loads(reply.ok.payload.to_string()).get("locators", [])
            proto = listen.split("/", 1)[0]
            for loc in locators:
                if loc.startswith(proto + "/"):
                    return loc
            raise RuntimeError(f"router listening on {listen!r} reports no {proto} locator: {locators}")
        raise RuntimeError("the router did not answer its admin-space query for its locators")

    @property
    def zid(self) -> str:
        """This router's Zenoh id (lower-case hex): what a host router's ACL names the run's router by."""
        return str(self.session.zid())

    def connected_routers(self) -> list[str]:
        """The zids of the routers this one has a link to now (a host's router: the run's, while the
        link between them lives)."""
        return [str(z) for z in self.session.info.routers_zid()]

    def options(self, **overrides: Any) -> ZenohOptions:
        """ZenohOptions for a session of this run (connected to this router)."""
        return ZenohOptions(connect=[self.endpoint], **overrides)

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()
        atexit.unregister(self.close)

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
