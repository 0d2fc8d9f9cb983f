"""Run some of a swarm's agents on this host: `python launch/host.py --connect ENDPOINT --agents 8-15
--credentials FILE`.

The other half of `launch/swarm.py --remote-agents 8-15`. This host gets a Zenoh router of its own that
joins the run's router at ENDPOINT (logging in as the host's router user), and its agents are clients of
that router with their own credentials, forked from the fork server as on the launcher's host
(launch/zygote.py). FILE is the host file the run wrote (`RUN/hosts/NAME.json`, comms/security.py
HostCredentials): the one file to copy here, holding this host's credentials and the run's settings for
its agents (scenario, planner, sim time, faults).

The launcher here carries out the run's kills of its agents (swarm/launch/kills) and its stops
(swarm/launch/stops: SIGSTOP, then SIGCONT `duration_s` wall seconds later, or when this launcher shuts
down first), writes its own `host_result.json` (its agents' exit codes, the kills and stops it carried
out, each agent's own stats) in a run folder of its own, and exits when the run ends (its agents exit
once the world's presence goes), when the link to the run's router is lost (then the run's world
records these agents as lost), or on Ctrl-C.
Exit code: 0 when the run ended (the world published its result), 1 when the world never came or went
without a result (the link lost, or the world killed), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from agent.planners import DroneConfig
from agent.planners.settings import PlannerSettings, settings_from_argv
from comms import keys
from comms.bus import Bus
from comms.ranges import format_ranges, parse_ranges
from comms.security import LAUNCHER_USER, HostCredentials, HostSecurity, SecurityError, agent_user
from comms.session import LOOPBACK_ANY_PORT, Router, ZenohOptions
from launch.paths import ROOT
from launch.processes import FORKABLE_PLANNERS, ProcessGroup, agent_argv, child_environment
from launch.run.run import run_dir_for
from world.scenarios import ScenarioError, parse_scenario

HOST_RESULT_NAME = "host_result.json"
# Wall seconds to wait for the run's world to appear (the run's launcher starts it with its own agents).
WORLD_WAIT_S = 120.0
# After the world's presence went: how long the agents get to exit by themselves (they do within 2 s:
# launch/run/supervise.py WORLD_LOSS_EXIT_BOUND_S) before the launcher stops them.
AGENT_EXIT_WAIT_S = 10.0
# The world publishes its result and then withdraws its token; they may reach this launcher's threads in
# either order: how long a vanished world gets for its result to turn up before it counts as lost.
RESULT_GRACE_S = 1.0
# How a stop carried out here ended (`resumed` of its entry in host_result.json's `stops`).
RESUMED_DUE = "due"  # SIGCONT after its duration_s
RESUMED_AT_SHUTDOWN = "shutdown"  # SIGCONT early: the run, or this launcher, ended first
RESUMED_EXITED = "exited"  # the agent was gone (killed while stopped): no SIGCONT
ENDINGS = {
    "run_ended": "the run ended (the world published its result)",
    "world_lost": "the world's presence went without a result (the link to the run's router lost,"
    " or the world killed)",
    "link_lost": "the link to the run's router is lost",
    "no_world": "the run's world never appeared",
    "agents_gone": "every agent of this host has exited",
    "interrupted": "interrupted",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="launch/host.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--connect",
        default=None,
        metavar="ENDPOINT",
        help="the run's router, e.g. tcp/10.0.0.1:7447 (default: the host file's, as the launcher saw it)",
    )
    parser.add_argument(
        "--agents", required=True, metavar="IDS", help="this host's agents, e.g. 8-15 (the host file's)"
    )
    parser.add_argument(
        "--credentials",
        required=True,
        metavar="FILE",
        help="the host file launch/swarm.py wrote for this host (RUN/hosts/NAME.json)",
    )
    parser.add_argument(
        "--planner", default=None, help="direct | learned | expert (default: the run's planner)"
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        help="the learned planner's model on this host (default: the run's path, if it exists here)",
    )
    parser.add_argument(
        "--listen",
        default=LOOPBACK_ANY_PORT,
        help="where this host's router listens for its agents (default %(default)s: loopback only)",
    )
    parser.add_argument("--out", default=str(ROOT / "runs"), help="this host's run folder goes under it")
    parser.add_argument(
        "--world-wait",
        type=float,
        default=WORLD_WAIT_S,
        metavar="S",
        help="wall seconds to wait for the run's world (default %(default)s)",
    )
    parser.add_argument("--grace", type=float, default=3.0, help="seconds between SIGTERM and SIGKILL")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--no-fork-server",
        action="store_true",
        help="start each agent as a fresh interpreter, not forked from launch/zygote.py",
    )
    return parser.parse_args(argv)


def host_run_dir(out: str, name: str) -> Path:
    """This host's own run folder, named as the launcher names its runs (launch/run/run.py)."""
    return run_dir_for(out, f"host-{name}")


class HostLauncher:
    """This host's agents and what happened to them; `run()` follows them until the run ends."""

    def __init__(
        self,
        args: argparse.Namespace,
        creds: HostCredentials,
        run_dir: Path,
        router: Router,
        security: HostSecurity | None,
        planner: PlannerSettings,
    ) -> None:
        self.args = args
        self.creds = creds
        self.run_dir = run_dir
        self.router = router
        self.security = security
        self.planner = planner
        self.group = ProcessGroup(run_dir / "logs")
        self.kills: list[dict[str, Any]] = []  # kills carried out here, in order
        self.stops: list[dict[str, Any]] = []  # stops carried out here, in order (each with its resume)
        self.kill_requests: queue.SimpleQueue[dict] = queue.SimpleQueue()
        self.stop_requests: queue.SimpleQueue[dict] = queue.SimpleQueue()
        self.paused: list[tuple[float, dict[str, Any]]] = []  # (time.monotonic() due, its entry in stops)
        self.wake = threading.Event()  # wakes the main loop at once when a notice comes
        self.ending = "interrupted"
        self.link_lost_at: float | None = None  # time.time() when the run's router was seen gone

    def options(self, user: str) -> ZenohOptions:
        """A client of this host's router: with `user`'s credentials file, or none (--insecure run)."""
        if self.security is None:
            return ZenohOptions(connect=[self.router.endpoint], mode="client")
        path = str(self.security.config_path(user))
        return ZenohOptions(connect=[self.router.endpoint], config_path=path, mode="client")

    def start_agents(self, scenario_path: Path) -> None:
        run = self.creds.run
        env = child_environment()
        if not self.args.no_fork_server and self.planner.planner in FORKABLE_PLANNERS:
            self.group.start_fork_server(planner=self.planner.planner, grace_s=self.args.grace, env=env)
        faults = [str(a) for a in run.get("fault_argv", [])]  # the run's receive-side faults
        flags = [str(a) for a in run.get("agent_flags", [])]
        for i in self.creds.agents:
            session = [*self.options(agent_user(i)).to_argv(), *faults]
            argv = agent_argv(i, scenario_path, session, self.run_dir, self.planner, flags)
            self.group.spawn_agent(f"agent-{i}", argv, env)

    def _on_kill(self, key: str, msg: dict) -> None:
        if int(msg["agent"]) in self.creds.agents:
            self.kill_requests.put(dict(msg))  # carried out by the main loop: handlers stay short
            self.wake.set()

    def _on_stop(self, key: str, msg: dict) -> None:
        if int(msg["agent"]) in self.creds.agents:
            self.stop_requests.put(dict(msg))
            self.wake.set()

    def _requests_for_live_agents(self, requests: queue.Queue) -> Iterator[tuple[dict, str]]:
        """(notice, process name) for each queued notice whose agent still runs here."""
        while True:
            try:
                msg = requests.get_nowait()
            except queue.Empty:
                return
            name = f"agent-{int(msg['agent'])}"
            child = self.group.children.get(name)
            if child is not None and child.alive():
                yield msg, name

    def _carry_out_kills(self) -> None:
        for msg, name in self._requests_for_live_agents(self.kill_requests):
            entry = {"agent": int(msg["agent"]), "t": msg["t"], "wall": time.time(), "detail": msg["detail"]}
            self.group.kill(name)
            entry["done_wall"] = time.time()
            self.kills.append(entry)
            print(f"host: killed {name} (the run's {msg['detail']}, sim t={msg['t']:.2f}s)")

    def _carry_out_stops(self) -> None:
        for msg, name in self._requests_for_live_agents(self.stop_requests):
            entry: dict[str, Any] = {
                "agent": int(msg["agent"]),
                "t": msg["t"],
                "tick": msg["tick"],
                "duration_s": msg["duration_s"],
                "detail": msg["detail"],
                "wall": time.time(),  # just before the SIGSTOP
                "resumed_wall": None,  # just before the SIGCONT
                "resumed": None,  # RESUMED_DUE, RESUMED_AT_SHUTDOWN or RESUMED_EXITED (no SIGCONT sent)
            }
            self.group.pause(name)
            self.stops.append(entry)
            # The duration is wall time on this host's clock: a hang is a wall-clock fault.
            self.paused.append((time.monotonic() + float(msg["duration_s"]), entry))
            print(
                f"host: stopped {name} for {msg['duration_s']:g} s (the run's {msg['detail']},"
                f" sim t={msg['t']:.2f}s)"
            )

    def _resume(self, entry: dict[str, Any], how: str, why: str) -> None:
        name = f"agent-{entry['agent']}"
        if not self.group.children[name].alive():  # killed while stopped: nothing to resume
            entry["resumed"] = RESUMED_EXITED
            return
        entry["resumed_wall"] = time.time()
        entry["resumed"] = how
        self.group.resume(name)
        print(f"host: resumed {name} ({why}, {entry['resumed_wall'] - entry['wall']:.2f} s after its stop)")

    def _resume_due(self) -> None:
        now = time.monotonic()
        for item in [p for p in self.paused if p[0] <= now]:
            self.paused.remove(item)
            self._resume(item[1], RESUMED_DUE, f"after {item[1]['duration_s']:g} s")

    def resume_paused(self, why: str) -> None:
        """SIGCONT every agent still stopped (the run or this launcher ends first): a stopped process
        cannot exit by itself, nor take its SIGTERM before the SIGKILL."""
        for _, entry in self.paused:
            self._resume(entry, RESUMED_AT_SHUTDOWN, why)
        self.paused.clear()

    def _agents(self) -> list[Any]:
        return [c for n, c in self.group.children.items() if n.startswith("agent-")]

    def run(self, interrupted: threading.Event) -> int:
        """Follow the run: kills, the world's presence, the link to the run's router. Exit code: 0 when
        the run ended, 1 when the world never came or the link was lost, 130 on Ctrl-C."""
        with Bus(self.options(LAUNCHER_USER), name=f"host-{self.creds.name}") as bus:
            result_seen = threading.Event()
            bus.subscribe("event", keys.LAUNCH_KILLS, self._on_kill)
            bus.subscribe("stop", keys.LAUNCH_STOPS, self._on_stop)
            bus.subscribe("result", keys.WORLD_RESULT, lambda key, msg: result_seen.set())
            bus.watch_presence(keys.ALL_PRESENCE)
            upstream = self.creds.router_zid
            started = time.monotonic()
            world_seen = False
            last_print = 0.0
            while not interrupted.is_set():
                self._carry_out_kills()
                self._carry_out_stops()
                self._resume_due()
                alive = bus.alive()
                if keys.WORLD_PRESENCE in alive:
                    if not world_seen and not self.args.quiet:
                        print("host: the run's world is present")
                    world_seen = True
                elif world_seen:
                    ended = result_seen.wait(RESULT_GRACE_S)
                    lost = upstream and upstream not in self.router.connected_routers()
                    self.ending = "run_ended" if ended else ("link_lost" if lost else "world_lost")
                    self.link_lost_at = time.time() if lost and not ended else None
                    break
                elif time.monotonic() - started > self.args.world_wait:
                    self.ending = "no_world"
                    break
                if upstream and upstream not in self.router.connected_routers():
                    self.ending = "link_lost"
                    self.link_lost_at = time.time()
                    break
                if not any(c.alive() for c in self._agents()):
                    self.ending = "agents_gone"
                    break
                now = time.monotonic()
                if not self.args.quiet and now - last_print > 5.0:
                    live = sum(c.alive() for c in self._agents())
                    print(
                        f"host: {live}/{len(self.creds.agents)} agents running, {len(self.kills)} killed,"
                        f" {len(self.paused)} stopped"
                    )
                    last_print = now
                self.wake.wait(0.02)
                self.wake.clear()
            self._carry_out_kills()
            self._resume_due()
        # Before waiting for the agents to exit by themselves: a stopped one could not.
        self.resume_paused(f"the run ended first ({self.ending})")
        if self.ending in ("link_lost", "world_lost"):
            print(
                f"host: {ENDINGS[self.ending]} ({self.creds.endpoint}): the run's world records this"
                " host's agents as lost; they exit as the world's presence goes",
                file=sys.stderr,
            )
        elif self.ending == "no_world":
            print(
                f"host: no world within {self.args.world_wait:g} s: is the run at {self.creds.endpoint}"
                " still waiting for this host?",
                file=sys.stderr,
            )
        if self.ending in ("run_ended", "world_lost", "link_lost", "agents_gone"):
            deadline = time.monotonic() + AGENT_EXIT_WAIT_S
            while any(c.alive() for c in self._agents()) and time.monotonic() < deadline:
                time.sleep(0.02)
        return {"run_ended": 0, "agents_gone": 0, "interrupted": 130}.get(self.ending, 1)

    def result(self) -> dict[str, Any]:
        stats = {p.stem: json.loads(p.read_text()) for p in sorted((self.run_dir / "agents").glob("*.json"))}
        return {
            "host": self.creds.name,
            "hostname": socket.gethostname(),
            "agents": list(self.creds.agents),
            "run_endpoint": self.creds.endpoint,
            "router": self.router.endpoint,
            "secured": self.security is not None,
            "planner": self.planner.planner,
            "scenario": self.creds.run.get("scenario_name"),
            "seed": self.creds.run.get("seed"),
            "ending": self.ending,
            "link_lost_wall": self.link_lost_at,
            "kills": self.kills,
            "stops": self.stops,
            "processes": {
                name: {"pid": c.pid, "exit_code": c.exit_code, "killed_on_purpose": c.killed_on_purpose}
                for name, c in self.group.children.items()
            },
            "agents_stats": stats,
        }


def host_planner(args: argparse.Namespace, run: dict[str, Any]) -> PlannerSettings:
    """The run's planner settings (its host file's agent flags for them), with this host's --planner
    and --checkpoint instead where given. ValueError / ScenarioError for settings that cannot fly."""
    argv = [str(a) for a in run.get("planner_argv", [])]
    argv += ["--planner", args.planner] if args.planner else []
    argv += ["--checkpoint", args.checkpoint] if args.checkpoint else []
    scenario = parse_scenario(yaml.safe_load(run["scenario_yaml"]), source=str(run.get("scenario_file")))
    return settings_from_argv(argv, DroneConfig.from_scenario(scenario), bool(run.get("sim_time")))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        creds = HostCredentials.load(args.credentials)
        agents = parse_ranges(args.agents, "--agents")
    except (SecurityError, ValueError) as err:
        print(f"host: {err}", file=sys.stderr)
        return 2
    if agents != creds.agents:
        print(
            f"host: --agents {format_ranges(agents)} but the host file {args.credentials} is for host"
            f" {creds.name!r} with agents {format_ranges(creds.agents)}",
            file=sys.stderr,
        )
        return 2
    run = creds.run
    name = args.planner or run.get("planner")
    if name not in FORKABLE_PLANNERS:
        print(
            f"host: unknown planner {name!r}; valid planners: {', '.join(FORKABLE_PLANNERS)}", file=sys.stderr
        )
        return 2
    if "scenario_yaml" not in run:
        print(f"host: the host file {args.credentials} carries no scenario", file=sys.stderr)
        return 2
    try:
        planner = host_planner(args, run)
    except (ScenarioError, ValueError) as err:
        print(f"host: {err}", file=sys.stderr)
        return 2
    if planner.planner == "learned" and not Path(str(planner.checkpoint)).is_file():
        print(
            f"host: the learned planner needs its model on this host: --checkpoint PATH"
            f" ({planner.checkpoint!r} is not here)",
            file=sys.stderr,
        )
        return 2
    if planner.planner != run.get("planner"):
        print(
            f"host: flying {planner.planner!r} where the run flies {run.get('planner')!r}"
            " (the world records the run's)"
        )
    creds.endpoint = args.connect or creds.endpoint
    run_dir = host_run_dir(args.out, creds.name)
    scenario_path = run_dir / str(run.get("scenario_file") or "scenario.yaml")
    scenario_path.write_text(run["scenario_yaml"])  # the agents read limits and sensing from it
    try:
        security = HostSecurity.setup(run_dir, creds) if creds.secured else None
    except SecurityError as err:
        print(f"host: {err}", file=sys.stderr)
        return 1
    interrupted = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: interrupted.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    # An --insecure run's host router has no ACL: still no gossip (its agents are clients).
    settings = security.router_settings() if security is not None else {"scouting/gossip/enabled": False}
    launcher: HostLauncher | None = None
    code = 1
    try:
        try:
            router = Router(listen=args.listen, settings=settings, connect=[creds.endpoint])
        except ConnectionError as err:
            print(f"host: {err}", file=sys.stderr)
            return 1
        with router:
            if security is not None:
                security.write_client_configs(router.endpoint)
            print(
                f"host: {creds.name!r}: router at {router.endpoint} joined the run's router at"
                f" {creds.endpoint}"
                f" ({'secured' if security else '--insecure run'}); agents {format_ranges(creds.agents)},"
                f" planner {planner.planner}; run folder {run_dir}"
            )
            launcher = HostLauncher(args, creds, run_dir, router, security, planner)
            try:
                launcher.start_agents(scenario_path)
                code = launcher.run(interrupted)
            finally:
                launcher.resume_paused("the host launcher stopped")  # recorded; stop_all would resume too
                launcher.group.stop_all(grace_s=args.grace)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if launcher is not None:
        result = launcher.result()
        (run_dir / HOST_RESULT_NAME).write_text(json.dumps(result, indent=2) + "\n")
        killed = ", ".join(str(k["agent"]) for k in launcher.kills) or "none"
        stopped = ", ".join(str(s["agent"]) for s in launcher.stops) or "none"
        print(
            f"host: {ENDINGS[launcher.ending]}; killed on the run's order: {killed}; stopped: {stopped};"
            f" result {run_dir / HOST_RESULT_NAME}"
        )
    return code


if __name__ == "__main__":
    sys.exit(main())
