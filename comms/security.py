"""Per-run credentials and the router's access control (Zenoh `usrpwd` authentication + ACL).

`RunSecurity.mint(folder, n_agents)` makes one user per process of a run, writes the router's
user/password dictionary and one client config per user (all mode 0600, in `folder`), and builds the
router's `access_control` block:

| user | may put / delete | may hold a liveliness token on |
| --- | --- | --- |
| `agent-K` | `swarm/K/traj`, `swarm/K/layer$*` | `swarm/K/alive` |
| `world` | `swarm/world/**`, `swarm/*/scan` | `swarm/world/**` |
| `launcher` (launcher and recorder) | `swarm/launch/**` (kill and stop notices) | nothing |
| `monitor` | nothing | `swarm/viewer/alive`, `swarm/foxglove/alive` (the views' "subscribed") |

Everyone may subscribe (data and liveliness) under `swarm/**` and receive what is published there;
everything else (other keys, queries, queryables, the admin space) is denied. The router enforces this on
the links of the sessions connected to it, so every process of a secured run is a Zenoh *client* of the
router: peers that meet directly bypass the router's ACL (eclipse-zenoh/zenoh#2137), and clients never
listen, so no one can meet them directly. docs/architecture.md ("Security") says what this does not cover.

Several hosts (launch/host.py): a run whose agents K.. live on another machine mints, for that host, a
router user `host-<name>` (in the run router's dictionary, allowed to put and hold tokens on exactly its
agents' keys) and the agents' passwords (*not* in the run router's dictionary: they log in to the host's
own router only). `HostCredentials` is the one file a host receives; `HostSecurity` is the host side: its
router's dictionary and ACL (its agents, its launcher, and the run's router, matched by zid) and its
processes' client configs.

No zenoh import: this module only writes files and builds the config blocks `session.Router` inserts.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from comms import keys

WORLD_USER = "world"
LAUNCHER_USER = "launcher"  # the launcher's own session and its recorder
MONITOR_USER = "monitor"  # subscribe-only: what users' own monitors get (monitor.json5)
DICTIONARY_NAME = "users.txt"  # the router's usrpwd dictionary: `user:password` lines
SECRETS_DIR = "secrets"  # in the run folder: the dictionary and the processes' own client configs
MONITOR_CONFIG_NAME = "monitor.json5"  # in the run folder itself: for users' monitors
HOSTS_DIR = "hosts"  # in the run folder: one file per remote host (HostCredentials), to copy there
HOST_FILE_FORMAT = "pcswarm-host/1"
UPSTREAM_SUBJECT = "upstream-router"  # a host router's ACL subject for the run's router (by zid)
_HOST_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")

_ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
_READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_WRITE_MESSAGES = ("put", "delete")


class SecurityError(RuntimeError):
    """Credentials that cannot be written or read; the message names the file."""


def agent_user(agent_id: int) -> str:
    """The username of agent `agent_id` (`agent-3`)."""
    keys.agent_prefix(agent_id)  # validates the id (KeyFormatError)
    return f"agent-{agent_id}"


def check_host_name(name: str) -> str:
    """A host's name (it names a Zenoh user and a file): lower-case letters, digits, `-`, `_`."""
    if not isinstance(name, str) or not _HOST_NAME.match(name):
        raise ValueError(
            f"host name must be 1-32 of a-z, 0-9, '-', '_' (starting with a letter or digit), got {name!r}"
        )
    return name


def host_user(name: str) -> str:
    """The username of remote host `name`'s router at the run's router (`host-b`)."""
    return f"host-{check_host_name(name)}"


def _rule(rule_id: str, flows: Iterable[str], messages: Iterable[str], key_exprs: Iterable[str]) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


def _policy(user: str, own_rules: list[str]) -> dict:
    """The policy of the subject named `user`: receive and subscribe, plus its own rules."""
    return {"id": user, "rules": ["receive", "subscribe", *own_rules], "subjects": [user]}


def _agent_rules(k: int) -> list[dict]:
    """Agent k's own rules: put its traj and layers, hold its presence token."""
    user = agent_user(k)
    own = [keys.traj(k), f"{keys.agent_prefix(k)}/layer$*"]
    return [
        _rule(f"{user}-publishes", ["ingress"], _WRITE_MESSAGES, own),
        _rule(f"{user}-presence", ["ingress"], ["liveliness_token"], [keys.presence(k)]),
    ]


def _common_rules() -> list[dict]:
    everything = f"{keys.PREFIX}/**"
    return [
        # What the router sends to anyone: data, liveliness and declarations under swarm/**.
        _rule("receive", ["egress"], _ALL_MESSAGES, [everything]),
        _rule("subscribe", ["ingress"], _READ_MESSAGES, [everything]),
    ]


def _check_hosts(n_agents: int, hosts: Mapping[str, Iterable[int]]) -> dict[str, tuple[int, ...]]:
    out: dict[str, tuple[int, ...]] = {}
    owner: dict[int, str] = {}
    for name, ids in hosts.items():
        check_host_name(name)
        out[name] = tuple(sorted(int(k) for k in ids))
        for k in out[name]:
            if not 0 <= k < n_agents:
                raise ValueError(f"host {name!r} names agent {k}: the run has agents 0..{n_agents - 1}")
            if k in owner:
                raise ValueError(f"agent {k} is given to two hosts: {owner[k]!r} and {name!r}")
            owner[k] = name
        if not out[name]:
            raise ValueError(f"host {name!r} has no agents")
    return out


def access_control(n_agents: int, hosts: Mapping[str, Iterable[int]] | None = None) -> dict[str, Any]:
    """The router's `access_control` block for a run of `n_agents` (default deny; see the module doc).

    `hosts`: remote host name -> its agent ids. Each host's router logs in as `host-<name>` and may put
    and hold tokens on exactly its agents' keys (what its own router lets each agent do, this router
    checks again for the host as a whole: a host cannot speak for another host's agents)."""
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 0:
        raise ValueError(f"n_agents must be a non-negative int, got {n_agents!r}")
    hosts = _check_hosts(n_agents, hosts or {})
    rules = [
        *_common_rules(),
        _rule(
            "world-publishes",
            ["ingress"],
            [*_WRITE_MESSAGES, "liveliness_token"],
            [keys.ALL_WORLD, keys.ALL_SCANS],
        ),
        # Its notices: kills (to the world and the hosts) and stops (to the hosts). No other user's put
        # rule reaches them, so a host's launcher may act on any notice the run's router let through.
        _rule("launcher-publishes", ["ingress"], _WRITE_MESSAGES, [keys.ALL_LAUNCH]),
        # The 3D view runs on the monitor's credentials and says with this token that it has subscribed
        # (the launcher waits for it before the world starts): that one token, nothing it could put.
        _rule("viewer-presence", ["ingress"], ["liveliness_token"], [keys.VIEWER_PRESENCE]),
        # The live Foxglove server likewise (launch/viewing/foxglove_live.py), with its own token.
        _rule("foxglove-presence", ["ingress"], ["liveliness_token"], [keys.FOXGLOVE_PRESENCE]),
    ]
    subjects = [
        {"id": WORLD_USER, "usernames": [WORLD_USER]},
        {"id": LAUNCHER_USER, "usernames": [LAUNCHER_USER]},
        {"id": MONITOR_USER, "usernames": [MONITOR_USER]},
    ]
    policies = [
        _policy(WORLD_USER, ["world-publishes"]),
        _policy(LAUNCHER_USER, ["launcher-publishes"]),
        _policy(MONITOR_USER, ["viewer-presence", "foxglove-presence"]),
    ]
    for k in range(n_agents):
        user = agent_user(k)
        rules += _agent_rules(k)
        subjects.append({"id": user, "usernames": [user]})
        policies.append(_policy(user, [f"{user}-publishes", f"{user}-presence"]))
    for name, ids in hosts.items():
        user = host_user(name)
        subjects.append({"id": user, "usernames": [user]})
        own = [f"{agent_user(k)}-{what}" for k in ids for what in ("publishes", "presence")]
        policies.append(_policy(user, own))
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def host_access_control(agent_ids: Iterable[int], upstream_zid: str) -> dict[str, Any]:
    """A host router's `access_control` block: its agents as at the run's router, its launcher
    subscribe-only, and the run's router (the link it connects, matched by that router's zid: the run's
    router does not log in to it) allowed everything under swarm/** both ways, since the run's router
    has checked its own clients already."""
    if not re.fullmatch(r"[0-9a-f]{1,32}", str(upstream_zid)):
        raise ValueError(f"the run router's zid must be lower-case hex, got {upstream_zid!r}")
    everything = f"{keys.PREFIX}/**"
    rules = [*_common_rules(), _rule(UPSTREAM_SUBJECT, ["ingress", "egress"], _ALL_MESSAGES, [everything])]
    subjects = [
        {"id": LAUNCHER_USER, "usernames": [LAUNCHER_USER]},
        {"id": UPSTREAM_SUBJECT, "zids": [str(upstream_zid)]},
    ]
    policies = [
        _policy(LAUNCHER_USER, []),
        {"id": UPSTREAM_SUBJECT, "rules": [UPSTREAM_SUBJECT], "subjects": [UPSTREAM_SUBJECT]},
    ]
    for k in sorted(set(agent_ids)):
        user = agent_user(k)
        rules += _agent_rules(k)
        subjects.append({"id": user, "usernames": [user]})
        policies.append(_policy(user, [f"{user}-publishes", f"{user}-presence"]))
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _write_private(path: Path, text: str) -> None:
    """Write `text` into a file only its owner may read (0600 from creation: no window)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT
    except OSError as err:
        raise SecurityError(f"cannot write credentials file {path}: {err.strerror or err}") from err


def client_config(endpoint: str, user: str | None = None, password: str | None = None) -> dict[str, Any]:
    """A Zenoh client config (as a dict) connecting to `endpoint` only, scouting off, with `usrpwd`
    credentials when `user` is given."""
    conf: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if user is not None:
        if password is None:
            raise ValueError(f"user {user!r} needs a password")
        conf["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return conf


def write_client_config(path: Path, endpoint: str, user: str | None, password: str | None, note: str) -> Path:
    """Write `client_config(...)` as JSON5 (JSON plus a `//` comment line), mode 0600; returns the path."""
    body = json.dumps(client_config(endpoint, user, password), indent=2)
    _write_private(path, f"// {note}\n{body}\n")
    return path


def _private_dir(path: Path) -> None:
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(path, 0o700)
    except OSError as err:
        raise SecurityError(f"cannot create {path}: {err.strerror or err}") from err


def _write_dictionary(path: Path, passwords: Mapping[str, str]) -> None:
    # token_urlsafe never contains ':' (the dictionary's separator) nor a newline.
    _write_private(path, "".join(f"{u}:{p}\n" for u, p in passwords.items()))


@dataclass
class RunSecurity:
    """One run's users and passwords, and the files that carry them (see the module doc)."""

    folder: Path  # the run folder
    n_agents: int
    passwords: dict[str, str] = field(repr=False)  # user -> password (never printed)
    endpoint: str | None = None  # set by `write_client_configs`, once the router is up
    hosts: dict[str, tuple[int, ...]] = field(default_factory=dict)  # remote host -> its agent ids

    @classmethod
    def mint(
        cls, folder: str | Path, n_agents: int, hosts: Mapping[str, Iterable[int]] | None = None
    ) -> RunSecurity:
        """Fresh random passwords for every user of the run; writes the router's dictionary.

        `hosts` (remote host name -> agent ids): those agents' passwords go into their host's file
        only (`write_host_file`), and each host gets a router user `host-<name>`."""
        hosts = _check_hosts(n_agents, hosts or {})
        users = [agent_user(k) for k in range(n_agents)] + [WORLD_USER, LAUNCHER_USER, MONITOR_USER]
        users += [host_user(name) for name in hosts]
        sec = cls(Path(folder), n_agents, {u: secrets.token_urlsafe(24) for u in users}, hosts=hosts)
        _private_dir(sec.secrets_dir)
        _write_dictionary(sec.dictionary_path, {u: sec.passwords[u] for u in sec.router_users()})
        return sec

    def remote_agents(self) -> set[int]:
        return {k for ids in self.hosts.values() for k in ids}

    def router_users(self) -> list[str]:
        """The users that log in to the run's router (remote agents log in to their host's router)."""
        remote = {agent_user(k) for k in self.remote_agents()}
        return [u for u in self.passwords if u not in remote]

    @property
    def secrets_dir(self) -> Path:
        return self.folder / SECRETS_DIR

    @property
    def dictionary_path(self) -> Path:
        return self.secrets_dir / DICTIONARY_NAME

    @property
    def monitor_config_path(self) -> Path:
        return self.folder / MONITOR_CONFIG_NAME

    def config_path(self, user: str) -> Path:
        """The client config file of `user` (the monitor's is `monitor_config_path`)."""
        if user not in self.passwords:
            raise KeyError(
                f"no user {user!r} in this run (users: agent-0..agent-{self.n_agents - 1}, "
                f"{WORLD_USER}, {LAUNCHER_USER}, {MONITOR_USER})"
            )
        return self.monitor_config_path if user == MONITOR_USER else self.secrets_dir / f"{user}.json5"

    def router_settings(self) -> dict[str, Any]:
        """Config keys for the run's router: the dictionary, the ACL, and no gossip (every process is a
        client; no one needs to learn of peers to meet them directly)."""
        if not self.dictionary_path.is_file():
            raise SecurityError(f"the router's credentials dictionary {self.dictionary_path} is missing")
        return {
            "transport/auth/usrpwd/dictionary_file": str(self.dictionary_path),
            "access_control": access_control(self.n_agents, self.hosts),
            "scouting/gossip/enabled": False,
        }

    def write_client_configs(self, endpoint: str) -> None:
        """One client config per user of this router, connecting to `endpoint` (its real locator).
        Remote agents and host routers get none here: their credentials travel in the host files."""
        self.endpoint = endpoint
        hosts = {host_user(name) for name in self.hosts}
        for user in self.router_users():
            if user in hosts:
                continue
            password = self.passwords[user]
            if user == MONITOR_USER:
                note = (
                    "Subscribe-only credentials for this run's router (dead with it): "
                    "python launch/monitor.py --config monitor.json5, or zenoh.Config.from_file"
                )
            else:
                note = f"Credentials of {user} for this run's router; used by launch/swarm.py"
            write_client_config(self.config_path(user), endpoint, user, password, note)

    def host_credentials(
        self, name: str, endpoint: str, router_zid: str, run: dict[str, Any]
    ) -> HostCredentials:
        """What remote host `name` needs: its router's login here, its agents' passwords, the run's
        settings for its agents. Nothing of any other process."""
        if name not in self.hosts:
            raise KeyError(f"no remote host {name!r} in this run (hosts: {', '.join(self.hosts) or 'none'})")
        ids = self.hosts[name]
        return HostCredentials(
            name=name,
            agents=ids,
            endpoint=endpoint,
            router_zid=router_zid,
            router_password=self.passwords[host_user(name)],
            agent_passwords={k: self.passwords[agent_user(k)] for k in ids},
            run=run,
        )


@dataclass
class HostCredentials:
    """The one file a remote host receives (`RUN/hosts/<name>.json`, mode 0600): where the run's router
    is and its zid (the host router's ACL names it), the host router's login there, its agents'
    passwords (for the host's own router), and the run's settings for its agents. An `--insecure` run's
    file has no passwords (`router_password` None)."""

    name: str
    agents: tuple[int, ...]
    endpoint: str
    router_zid: str | None
    router_password: str | None = field(repr=False)
    agent_passwords: dict[int, str] = field(repr=False)
    run: dict[str, Any] = field(default_factory=dict)

    @property
    def secured(self) -> bool:
        return self.router_password is not None

    def to_doc(self) -> dict[str, Any]:
        return {
            "format": HOST_FILE_FORMAT,
            "host": self.name,
            "agents": list(self.agents),
            "endpoint": self.endpoint,
            "router_zid": self.router_zid,
            "router_user": host_user(self.name) if self.secured else None,
            "router_password": self.router_password,
            "agent_passwords": {str(k): v for k, v in self.agent_passwords.items()},
            "run": self.run,
        }

    def write(self, path: Path) -> Path:
        _private_dir(path.parent)
        _write_private(path, json.dumps(self.to_doc(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> HostCredentials:
        """Read a host file; SecurityError naming the file and the field when it is not one."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except OSError as err:
            raise SecurityError(f"cannot read host file {path}: {err.strerror or err}") from err
        except ValueError as err:
            raise SecurityError(f"host file {path} is not JSON: {err}") from err

        def bad(what: str) -> SecurityError:
            return SecurityError(f"host file {path}: {what} (write one with launch/swarm.py --remote-agents)")

        if not isinstance(doc, dict) or doc.get("format") != HOST_FILE_FORMAT:
            raise bad(f"'format' must be {HOST_FILE_FORMAT!r}")
        try:
            name = check_host_name(doc["host"])
            agents = tuple(int(k) for k in doc["agents"])
            endpoint = str(doc["endpoint"])
            password = doc.get("router_password")
            passwords = {int(k): str(v) for k, v in (doc.get("agent_passwords") or {}).items()}
            run = dict(doc.get("run") or {})
        except (KeyError, TypeError, ValueError) as err:
            raise bad(f"missing or malformed field ({err})") from None
        if not agents:
            raise bad("'agents' is empty")
        if password is not None and set(passwords) != set(agents):
            raise bad("'agent_passwords' must hold exactly the host's agents")
        zid = doc.get("router_zid")
        if password is not None and not isinstance(zid, str):
            raise bad("a secured run's file needs 'router_zid'")
        return cls(name, agents, endpoint, zid, password, passwords, run)


@dataclass
class HostSecurity:
    """A remote host's side (launch/host.py): its own router's dictionary (its agents, as the run gave
    them, and a fresh `launcher` password for the host's own session) and ACL, and the client configs
    of its processes, in `folder/secrets`."""

    folder: Path  # the host's run folder
    credentials: HostCredentials
    passwords: dict[str, str] = field(repr=False)

    @classmethod
    def setup(cls, folder: str | Path, credentials: HostCredentials) -> HostSecurity:
        if not credentials.secured:
            raise SecurityError(f"host file of {credentials.name!r} holds no credentials (an --insecure run)")
        passwords = {agent_user(k): p for k, p in credentials.agent_passwords.items()}
        passwords[LAUNCHER_USER] = secrets.token_urlsafe(24)
        sec = cls(Path(folder), credentials, passwords)
        _private_dir(sec.secrets_dir)
        _write_dictionary(sec.dictionary_path, passwords)
        return sec

    @property
    def secrets_dir(self) -> Path:
        return self.folder / SECRETS_DIR

    @property
    def dictionary_path(self) -> Path:
        return self.secrets_dir / DICTIONARY_NAME

    def config_path(self, user: str) -> Path:
        if user not in self.passwords:
            raise KeyError(f"no user {user!r} on host {self.credentials.name!r}")
        return self.secrets_dir / f"{user}.json5"

    def router_settings(self) -> dict[str, Any]:
        """Config keys for the host's router: its dictionary and ACL, and its own login at the run's
        router (Zenoh sends `usrpwd` user/password when it opens a link, checks the dictionary when it
        accepts one)."""
        c = self.credentials
        return {
            "transport/auth/usrpwd/dictionary_file": str(self.dictionary_path),
            "transport/auth/usrpwd/user": host_user(c.name),
            "transport/auth/usrpwd/password": c.router_password,
            "access_control": host_access_control(c.agents, str(c.router_zid)),
            "scouting/gossip/enabled": False,
        }

    def write_client_configs(self, endpoint: str) -> None:
        """One client config per user, connecting to the host's router at `endpoint`."""
        for user, password in self.passwords.items():
            note = f"Credentials of {user} for host {self.credentials.name}'s router; used by launch/host.py"
            write_client_config(self.config_path(user), endpoint, user, password, note)
