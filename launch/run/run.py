"""A run, end to end: `run(config)` starts the router, the recorder, the world and one process per
drone (each in its own process group), supervises them to the end, stops every child (SIGTERM, then
SIGKILL after the grace period) and writes the result (launch/swarm.py is its command line)."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from comms import keys
from comms.bus import Bus
from comms.faults import FaultConfig
from comms.recorder import Recorder
from comms.recording import RECORDING_NAME
from comms.security import (
    LAUNCHER_USER,
    MONITOR_CONFIG_NAME,
    WORLD_USER,
    RunSecurity,
    SecurityError,
    agent_user,
    write_client_config,
)
from comms.session import Router, ZenohOptions
from launch.processes import ProcessGroup, agent_argv, child_environment
from launch.run.config import ROOT, RunConfig, process_flags
from launch.run.faults import fault_source_lines
from launch.run.remote import hosts_entry, wait_for_remote, write_host_files
from launch.run.results import finish, partial_result, run_metadata
from launch.run.supervise import Outcome, supervise
from launch.viewing.foxglove_live import start_server_process, stop_server_process
from launch.viewing.live import wait_for_viewer

VIEWER_START_S = 30.0  # how long --viz waits for the viewer to subscribe before the world starts
# Seconds to wait, after the world exits, for its result message to reach the recorder.
RESULT_WAIT_S = 2.0


def run(config: RunConfig) -> int:
    """Fly the run `config` describes and write RUN/result.json. Exit code: 0 for a run that went to its
    end (or to the world's kill, when asked), 1 if aborted, the world failed or the run's credentials
    could not be made, 2 without the 3D view's extra for --viz, 130 on Ctrl-C."""
    planner, faults, run_faults, n = config.planner, config.network, config.faults, config.n
    scenario, expanded = config.scenario, config.expanded
    print(f"swarm: {planner.describe()}")
    if config.viz is not None and importlib.util.find_spec("rerun") is None:
        print("swarm: --viz needs the optional viewer: pip install -e .[viz] (rerun-sdk)", file=sys.stderr)
        return 2
    if config.foxglove is not None and importlib.util.find_spec("foxglove") is None:
        print("swarm: --foxglove needs the optional extra: pip install -e .[foxglove]", file=sys.stderr)
        return 2

    run_dir = run_dir_for(str(config.out), scenario.name)
    try:
        security = None if config.insecure else RunSecurity.mint(run_dir, n, dict(config.remote))
    except SecurityError as err:
        print(f"swarm: {err}", file=sys.stderr)
        return 1
    group = ProcessGroup(run_dir / "logs")
    interrupted = threading.Event()
    aborted = False
    recorder: Recorder | None = None
    recording: dict | None = None
    viewer: subprocess.Popen | None = None
    foxglove: subprocess.Popen | None = None
    outcome = Outcome()
    host_files: dict[str, Path] = {}  # remote host -> its host file (--remote-agents)
    previous = {
        sig: signal.signal(sig, lambda *_: interrupted.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        settings = security.router_settings() if security else None
        with Router(listen=config.listen, settings=settings) as router:
            monitor_config = write_access(router.endpoint, run_dir, security)
            print(
                f"swarm: router at {router.endpoint}  "
                f"(attach: python launch/monitor.py --config {monitor_config})"
            )
            if security is not None:
                print(
                    f"swarm: secured: per-run credentials in {security.secrets_dir} and {monitor_config}"
                    " (subscribe-only), router ACL on, every process a Zenoh client of the router"
                )
            else:
                print(
                    "swarm: --insecure: no authentication and no access control; anyone who reaches "
                    f"{router.endpoint} may publish on any swarm/** key (agents are peers)"
                )
            print(
                f"swarm: {n} agents, scenario {scenario.name}, seed {expanded.seed}, "
                f"{'sim time' if config.sim_time else 'real time'}; run folder {run_dir}"
            )
            print(f"swarm: faults: {faults.describe()}")
            for line in fault_source_lines(run_faults, config.scenario_file):
                print(line)
            host_files = write_host_files(run_dir, router, security, config.remote, host_run_settings(config))
            if run_faults.kill_random is not None:
                spec, label, _ = run_faults.kill_random
                drawn = ", ".join(
                    f"{k.agent} at {k.at_s:g} s" for k, lb, _ in run_faults.kills if lb == label
                )
                print(f"swarm: {label} {spec.fraction:g}: agents {drawn} (seed {faults.seed})")
            launcher_opts = session_options(router.endpoint, security, LAUNCHER_USER)
            # Subscribed before any other process starts, so the recording misses nothing.
            metadata = run_metadata(config)
            recorder = Recorder(launcher_opts, run_dir / RECORDING_NAME, metadata) if config.record else None
            # The viewer subscribes like any monitor, before the world starts, so it misses nothing.
            viewer = start_viewer(config.viz, monitor_config, run_dir, config.scenario_file, launcher_opts)
            if config.foxglove is not None:  # likewise, at a lower CPU priority than the agents
                fox = config.foxglove, monitor_config, run_dir, config.scenario_file, launcher_opts
                foxglove = start_server_process(*fox, nice=min(19, config.agent_nice + 5))
            world_session = session_options(router.endpoint, security, WORLD_USER, faults)
            env = child_environment()
            if config.fork_server:
                # Importing (torch: seconds) overlaps with the world's start-up.
                group.start_fork_server(planner=planner.planner, grace_s=config.grace_s, env=env)
            world = group.spawn("world", world_argv(config, world_session, run_dir), env)
            for i in range(n):
                if i in config.remote_ids:
                    continue  # its host's launcher starts it (launch/host.py)
                session = session_options(router.endpoint, security, agent_user(i), faults).to_argv()
                argv = agent_argv(i, config.scenario_file, session, run_dir, planner, process_flags(config))
                group.spawn_agent(f"agent-{i}", argv, env)
            try:
                with Bus(launcher_opts, name="launcher") as bus:
                    remote = config.remote, config.remote_timeout_s, config.quiet
                    if config.remote and not wait_for_remote(bus, world, *remote, host_files, interrupted):
                        outcome.aborted = True
                    else:
                        outcome = supervise(bus, group, world, config, interrupted)
                    aborted = outcome.aborted
            finally:
                if recorder is not None:
                    ended_early = aborted or interrupted.is_set() or outcome.world_killed is not None
                    recording = close_recorder(recorder, wait=not ended_early)
    finally:
        if recorder is not None and recording is None:  # a start-up failure: still finish the file
            recorder.close()
        group.stop_all(grace_s=config.grace_s)
        stop_viewer(viewer, config.grace_s)
        stop_server_process(foxglove, config.grace_s)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return finish(
        run_dir,
        group,
        interrupted.is_set(),
        aborted,
        recording,
        secured=security is not None,
        faults=faults,
        outcome=outcome,
        run_faults=run_faults,
        partial=lambda: partial_result(config, outcome),
        hosts=hosts_entry(config.remote, n, config.insecure, host_files),
    )


def world_argv(config: RunConfig, session: ZenohOptions, run_dir: Path) -> list[str]:
    """The world process's command line (`python -m world`): the scenario, its session and the clock."""
    argv = [
        sys.executable,
        "-m",
        "world",
        "--scenario",
        str(config.scenario_file),
        *session.to_argv(),
        "--n",
        str(config.n),
        "--seed",
        str(config.expanded.seed),
        "--planner",
        config.planner.planner,
        "--result",
        str(run_dir / "world_result.json"),
    ]
    if config.sim_time:
        argv.append("--sim-time")
    elif config.rtf is not None:
        argv += ["--rtf", config.rtf]
    if config.timeout_s is not None:
        argv += ["--timeout", str(config.timeout_s)]
    if config.tick_deadline_s is not None:
        argv += ["--tick-deadline", str(config.tick_deadline_s)]
    if config.remote:
        # The launcher gives up on remote hosts first, with an error naming them: the world must not
        # start without them before that.
        argv += ["--startup-timeout", str(config.remote_timeout_s + 60.0)]
    return argv


def host_run_settings(config: RunConfig) -> dict[str, Any]:
    """The `run` section of every remote host's file (comms/security.py HostCredentials): what
    launch/host.py needs to start its agents as this launcher starts its own."""
    return {
        "scenario_name": config.scenario.name,
        "scenario_file": Path(config.scenario_file).name,
        "scenario_yaml": Path(config.scenario_file).read_text(),
        "seed": config.expanded.seed,
        "n_agents": config.n,
        "planner": config.planner.planner,
        "planner_argv": config.planner.to_argv(),
        "agent_flags": process_flags(config),
        "fault_argv": config.network.to_argv(),
        "sim_time": config.sim_time,
    }


def run_dir_for(out: str, scenario_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(out) / f"{stamp}-{scenario_name}"
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}-{k}"), k + 1
    path.mkdir(parents=True)
    return path


def start_viewer(
    viz: str | None, monitor_config: Path, run_dir: Path, scenario: str, launcher_opts: ZenohOptions
) -> subprocess.Popen | None:
    """launch/viz.py on the run with the monitor's subscribe-only credentials (a native viewer, or an
    .rrd file); its log goes to RUN/logs/viz.log. It ends by itself when the world publishes its result.
    Waits (on a session of `launcher_opts`) until the viewer holds its presence token, i.e. has
    subscribed (launch/viewing/live.py), for at most VIEWER_START_S."""
    if viz is None:
        return None
    sink = ["--save", viz] if viz else ["--spawn"]
    argv = [sys.executable, str(ROOT / "launch" / "viz.py"), "--config", str(monitor_config)]
    argv += ["--scenario", str(scenario), *sink]
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "logs" / "viz.log"
    with open(log_path, "ab") as log:
        viewer = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
    with Bus(launcher_opts, name="launcher-viewer-wait") as bus:
        ready = wait_for_viewer(bus, VIEWER_START_S, running=lambda: viewer.poll() is None)
    if not ready:
        # It died or is slow to start: the run goes on without waiting (the log says why).
        why = (
            f"exited with code {viewer.returncode}"
            if viewer.poll() is not None
            else f"holds no presence token ({keys.VIEWER_PRESENCE}) after {VIEWER_START_S:g} s"
        )
        print(f"swarm: the 3D view has not subscribed: it {why}; the run goes on; see {log_path}")
    sink_name = f"file {viz}" if viz else "a native viewer"
    print(f"swarm: 3D view: {sink_name} (log {log_path})")
    return viewer


def stop_viewer(viewer: subprocess.Popen | None, grace_s: float) -> None:
    """Give the viewer time to write what it holds, then stop it; its failure never fails the run."""
    if viewer is None:
        return
    try:
        viewer.wait(timeout=max(grace_s, 5.0))
    except subprocess.TimeoutExpired:
        viewer.terminate()
        try:
            viewer.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            viewer.kill()
    if viewer.returncode not in (0, None):
        print(f"swarm: the 3D view exited with code {viewer.returncode} (see logs/viz.log)", file=sys.stderr)


def write_access(endpoint: str, run_dir: Path, security: RunSecurity | None) -> Path:
    """Write the run's client configs (the processes' own, and monitor.json5); returns monitor.json5's
    path. An --insecure run's monitor.json5 holds the endpoint only."""
    if security is not None:
        security.write_client_configs(endpoint)
        return security.monitor_config_path
    note = "Client config for this --insecure run's router (no credentials): launch/monitor.py --config"
    return write_client_config(run_dir / MONITOR_CONFIG_NAME, endpoint, None, None, note)


def session_options(
    endpoint: str, security: RunSecurity | None, user: str, faults: FaultConfig | None = None
) -> ZenohOptions:
    """How a process of the run joins it: a client with `user`'s credentials file, or (--insecure) a peer
    connected to the router. The lease is the default either way; `faults` (comms/faults.py) are what
    the process's Bus does to what it receives (the launcher's own sessions get none)."""
    faults = faults or FaultConfig()
    if security is None:
        return ZenohOptions(connect=[endpoint], faults=faults)
    # Flags only repeat the file (the config file names mode and endpoint as well).
    return ZenohOptions(
        connect=[endpoint], config_path=str(security.config_path(user)), mode="client", faults=faults
    )


def close_recorder(recorder: Recorder, wait: bool) -> dict:
    """Finish the recording (after the world's result reached it, unless the run ended early) and
    return what result.json says of it."""
    if wait and not recorder.wait_for(keys.WORLD_RESULT, RESULT_WAIT_S):
        print(f"swarm: the recorder did not see the world's result within {RESULT_WAIT_S} s", file=sys.stderr)
    recorder.close()
    return {
        "file": recorder.path.name,
        "bytes": recorder.path.stat().st_size,
        "messages": sum(recorder.writer.counts.values()),
        "by_class": recorder.counts_by_class(),
    }
