"""Zenoh session configuration: the flags every launch script shares, a loopback router, and peer sessions.

A run is one `Router` on a loopback TCP port plus peer sessions connected to it, with multicast scouting
off, so two runs on one host never see each other. Peers learn of each other through the router (gossip)
and then talk directly over loopback. Only `comms/` imports zenoh.
"""

from __future__ import annotations

import argparse
import atexit
import json
import logging
from dataclasses import dataclass, field, replace
from typing import Any

import zenoh

log = logging.getLogger(__name__)

# Link lease: how long a silent link lives before Zenoh declares the peer gone (and drops its
# liveliness tokens). A SIGKILLed process closes its sockets, so it vanishes within milliseconds
# whatever the lease; the lease bounds the case of a hung process or a dead link. 1000 ms was the
# shortest lease with no false expiries with 20 loaded processes on a 2-core machine (comms/README.md).
DEFAULT_LEASE_MS = 1000
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
MODES = ("peer", "client")


@dataclass
class ZenohOptions:
    """How a process joins the run's Zenoh network (the shared `--connect/--listen/--config/--lease-ms`)."""

    connect: list[str] = field(default_factory=list)  # router endpoint(s), e.g. "tcp/127.0.0.1:7447"
    listen: list[str] = field(default_factory=lambda: [LOOPBACK_ANY_PORT])
    config_path: str | None = None  # a Zenoh JSON5 file for anything else (TLS, buffers, ...)
    lease_ms: int = DEFAULT_LEASE_MS
    mode: str = "peer"  # "client" relays everything through the router (one link per process)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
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
            mode=getattr(ns, "zenoh_mode", "peer"),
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
        argv += ["--lease-ms", str(self.lease_ms), "--zenoh-mode", self.mode]
        return argv

    def connected_to(self, endpoint: str) -> ZenohOptions:
        """A copy connecting to `endpoint` (typically `Router.endpoint`)."""
        return replace(self, connect=[endpoint])

    def to_config(self, name: str | None = None) -> zenoh.Config:
        """The zenoh.Config of a session with these options."""
        conf = _base_config(self.config_path)
        _insert(conf, "mode", self.mode)
        _insert(conf, "connect/endpoints", self.connect)
        # A client does not listen: it reaches everything through its router.
        _insert(conf, "listen/endpoints", self.listen if self.mode == "peer" else [])
        _insert(conf, "transport/link/tx/lease", self.lease_ms)
        if name:
            _insert(conf, "metadata", {"name": name})  # shown in the admin space, handy when debugging
        return conf


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the Zenoh flags every launch script shares; read them back with `ZenohOptions.from_args`."""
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
        "--config", dest="zenoh_config", metavar="FILE", help="Zenoh JSON5 config file; the flags override it"
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=DEFAULT_LEASE_MS,
        help=f"Zenoh link lease in ms: a hung peer is declared gone after it (default {DEFAULT_LEASE_MS})",
    )
    g.add_argument("--zenoh-mode", choices=MODES, default="peer", help="Zenoh session mode (default peer)")
    return parser


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def _base_config(config_path: str | None) -> zenoh.Config:
    conf = zenoh.Config.from_file(config_path) if config_path else zenoh.Config()
    # Multicast scouting would find other runs (and other people's Zenoh) on the LAN; off unless a
    # config file asks for it explicitly.
    if json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        _insert(conf, "scouting/multicast/enabled", False)
    return conf


def open_session(opts: ZenohOptions, name: str | None = None) -> zenoh.Session:
    """Open a peer (or client) session with `opts`. The caller closes it."""
    if not opts.connect:
        log.warning("no --connect endpoint: this session only sees itself (multicast scouting is off)")
    return zenoh.open(opts.to_config(name))


class Router:
    """A Zenoh router inside this Python process, on loopback; peers connect to `.endpoint`.

    `listen` defaults to port 0: the OS picks a free port and the real locator is read back from the
    router's admin space, so concurrent runs never fight over a port.
    """

    def __init__(
        self,
        listen: str = LOOPBACK_ANY_PORT,
        lease_ms: int = DEFAULT_LEASE_MS,
        config_path: str | None = None,
    ) -> None:
        conf = _base_config(config_path)
        _insert(conf, "mode", "router")
        _insert(conf, "listen/endpoints", [listen])
        _insert(conf, "transport/link/tx/lease", lease_ms)
        # Routers wait `scouting/delay` (500 ms) on open for scouting replies; with multicast off
        # there are none to wait for.
        _insert(conf, "scouting/delay", 0)
        # Read-only admin space: where the bound locator (the real port) is found.
        _insert(conf, "adminspace/enabled", True)
        _insert(conf, "adminspace/permissions", {"read": True, "write": False})
        self.session: zenoh.Session = zenoh.open(conf)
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
