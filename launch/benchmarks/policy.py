"""Speed and memory of the learned planner as one drone runs it: `bench_policy()` (latency of a full
plan, network FLOPs against the machine's single-thread sgemm rate, per-stage breakdown, saliency
cost) and `bench_memory()` (PSS of a fresh agent-like process). `launch/bench.py --only policy`.

Weights are random (a trained network does the same arithmetic); the QP is agent/projection.py's (ProxQP)
or agent/projection_daqp.py's (DAQP).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from agent.policy.checkpoint import save_checkpoint
from agent.policy.config import PolicyConfig, default_config
from agent.policy.features import Observation, build_observation
from agent.policy.model import PolicyNet
from agent.policy.pointnet import masked_max
from agent.policy.runtime import LearnedPolicy
from agent.policy.saliency import point_saliency, pointbackprop
from launch.paths import ROOT
from launch.processes import child_environment


def _ms(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean())}


def _time(fn: Callable[[], Any], repeats: int, warmup: int = 10) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return _ms(samples)


def sgemm_rate(n: int = 1024, repeats: int = 20) -> float:
    """Median single-precision GEMM rate (GFLOP/s) of an n x n torch matmul on the current threads."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    out = torch.empty(n, n)
    with torch.inference_mode():
        t = _time(lambda: torch.mm(a, b, out=out), repeats, warmup=3)["p50"]
    return 2 * n**3 / (t * 1e-3) / 1e9


def _scan(rng: np.random.Generator, n_points: int, radius: float) -> np.ndarray:
    """Points on a few obstacle-like surfaces around the drone (world-frame offsets, within R)."""
    centres = rng.uniform(-0.7 * radius, 0.7 * radius, size=(6, 3))
    sizes = rng.uniform(0.2, 0.8, size=6)
    which = rng.integers(0, 6, size=n_points)
    dirs = rng.normal(size=(n_points, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = centres[which] + dirs * sizes[which, None]
    norms = np.linalg.norm(pts, axis=1, keepdims=True)
    return np.where(norms > radius, pts / norms * radius * 0.99, pts)


def _flops(fn: Callable[[], Any]) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def analytic_flops(config: PolicyConfig, n_points: int, n_neighbours: int) -> dict[str, int]:
    """Multiply-adds x 2 of one forward_agent for the PointNet + DMoN encoder, counted by hand from the
    layer widths (elementwise work excluded, as FlopCounterMode does); a cross-check of the counter."""
    c, m = config, n_points
    if c.point_encoder == "pointnet2_maxpool":
        raise ValueError("analytic_flops covers the PointNet encoders only")
    widths = (3, *c.tnet_widths)
    tnet = sum(m * a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    fc = (c.tnet_widths[-1], *c.tnet_fc_widths, 9)
    tnet += sum(a * b for a, b in zip(fc[:-1], fc[1:], strict=True))
    pw = (3, *c.pointnet_widths)
    pointnet = tnet + 3 * 3 * pw[1] + sum(m * a * b for a, b in zip(pw[:-1], pw[1:], strict=True))
    k = c.n_clusters
    dmon = m * pw[-1] * (k + 1) + m * k if c.point_encoder == "pointnet_dmon" else 0
    gnn = 0
    dims = [(c.traj_input_dim, c.traj_widths)] + ([(pw[-1], c.collision_widths)] if c.use_constraint else [])
    for in_dim, branch in dims:
        for out_dim in branch:
            if c.gnn:
                h, g = c.codec_hidden, c.G
                codec = in_dim * h + h * g  # encoder
                codec += (g * h + h * in_dim) * (2 if c.self_through_codec else 1)  # decoder(s)
                attention = (g * g + 2 * n_neighbours * g) if n_neighbours else 0
                gnn += codec + attention + 2 * in_dim * out_dim
            else:
                gnn += in_dim * out_dim
            in_dim = out_dim
    if c.use_constraint:
        gnn += c.collision_widths[-1] * 30
    out = {"pointnet": 2 * pointnet, "dmon": 2 * dmon, "gnn": 2 * gnn}
    out["total"] = sum(out.values())
    return out


def network_flops(model: PolicyNet, obs: Observation, heard: dict[int, torch.Tensor]) -> dict[str, int]:
    """FLOPs of one forward_agent, total and by stage, counted by torch.utils.flop_counter (matrix
    products only; elementwise work is not counted)."""
    encoder = model.point_encoder
    points = obs.points[obs.mask]
    stacked = (
        torch.stack(list(heard.values())) if heard else torch.zeros(0, model.n_message_layers, model.config.G)
    )
    with torch.inference_mode():
        flops = {"total": _flops(lambda: model.forward_agent(obs, heard))}
        flops["pointnet"] = _flops(lambda: encoder(points))
        if model.dmon is not None:
            features = encoder(points).features
            flops["dmon"] = _flops(lambda: model.dmon(features))
        summary = model.summarise_points(points, None)
        flops["gnn"] = _flops(lambda: model.agent_layers(summary, obs.state, stacked))
    return flops


def bench_policy(
    n_points: int = 1500,
    n_neighbours: int = 4,
    repeats: int = 300,
    config: PolicyConfig | None = None,
    seed: int = 0,
    qp: str = "proxqp",
    gnn_layers: str = "torch",
) -> dict[str, Any]:
    """One agent's plan (features + network + the QP projection) at n_points on one thread; `qp`: its
    solver, "proxqp" (agent/projection.py) or "daqp" (agent/projection_daqp.py); `gnn_layers`: the
    runtime's GNN layers, "torch" or "numpy" (agent/policy/numpy_layers.py).

    Sets torch to one thread for the process (as the agent does). Times are ms; `stages` are timed
    in isolation, so they need not add up to `plan` exactly.
    """
    from agent.projection import Limits  # numpy/proxsuite/daqp; kept out of import time
    from agent.projection_daqp import make_projector
    from comms.trajectory import BSpline

    cfg = (config or default_config()).replace(n_points=n_points)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = PolicyNet(cfg)
    if hasattr(model.point_encoder, "tnet"):  # a non-identity T-Net, as after training
        torch.nn.init.normal_(model.point_encoder.tnet.out.weight, std=0.05)
    policy = LearnedPolicy.from_model(model, threads=1, gnn_layers=gnn_layers)
    projector = make_projector(qp, BSpline(cfg.horizon), Limits(np.array(cfg.v_max), np.array(cfg.a_max)))
    L, G = cfg.n_message_layers, cfg.G
    messages = {j: rng.normal(size=(L, G)).astype(np.float32) for j in range(n_neighbours)}
    scenes = []
    for _ in range(8):
        v = rng.uniform(-0.5, 0.5, 3) * np.array(cfg.v_max)
        a = rng.uniform(-0.3, 0.3, 3) * np.array(cfg.a_max)
        scenes.append((_scan(rng, n_points, cfg.R), v, a, np.array([1.0, 0, 0, 0]), rng.uniform(-20, 20, 3)))

    sgemm_before = sgemm_rate()
    total, network, features, qp_times = [], [], [], []
    statuses: Counter[str] = Counter()
    warmup = 30
    for i in range(warmup + repeats):
        pts, v, a, quat, goal = scenes[i % len(scenes)]
        t0 = time.perf_counter()
        out = policy.plan(pts, v, a, quat, goal, messages)
        t1 = time.perf_counter()
        projection = projector.project(out.q_star, v, a, out.g)
        t2 = time.perf_counter()
        if i >= warmup:
            total.append(t2 - t0)
            network.append(out.timings["network"] * 1e-3)
            features.append(out.timings["features"] * 1e-3)
            qp_times.append(t2 - t1)
            statuses[str(getattr(projection.status, "value", projection.status))] += 1
    sgemm_after = sgemm_rate()
    sgemm = 0.5 * (sgemm_before + sgemm_after)

    pts, v, a, quat, goal = scenes[0]
    obs = build_observation(pts, v, a, quat, goal, cfg)
    heard = torch.stack([torch.from_numpy(m) for m in messages.values()]) if L else torch.zeros(0, 0, G)
    heard_dict = {j: torch.from_numpy(m) for j, m in messages.items()}
    points = obs.points[obs.mask]
    stages: dict[str, Any] = {}
    flops = network_flops(model, obs, heard_dict)
    with torch.inference_mode():
        stages["features"] = _ms(features)
        encoder = model.point_encoder
        stages["pointnet"] = _time(lambda: encoder(points), repeats)
        if model.dmon is not None:
            pn = encoder(points)
            stages["dmon"] = _time(lambda: model.dmon(pn.features), repeats)
            stages["maxpool"] = _time(lambda: masked_max(pn.features, None), repeats)
        summary = model.summarise_points(points, None)
        stages["gnn"] = _time(lambda: model.agent_layers(summary, obs.state, heard), repeats)
        stages["qp"] = _ms(qp_times)
        saliency: dict[str, Any] = {}
        if hasattr(encoder, "tnet"):
            inter = encoder(points).intermediates
            saliency["pointbackprop_only"] = _time(lambda: pointbackprop(inter), repeats)
            saliency["with_pointnet_pass"] = _time(lambda: point_saliency(model, points), repeats)

    plan = _ms(total)
    net = _ms(network)
    achieved = flops["total"] / (net["p50"] * 1e-3) / 1e9
    if saliency:
        saliency["fraction_of_plan_p50"] = saliency["pointbackprop_only"]["p50"] / plan["p50"]
        saliency["fraction_of_plan_p50_with_pointnet_pass"] = (
            saliency["with_pointnet_pass"]["p50"] / plan["p50"]
        )
    return {
        "n_points": n_points,
        "n_neighbours": n_neighbours,
        "qp": qp,
        "gnn_layers": gnn_layers,
        "repeats": repeats,
        "threads": torch.get_num_threads(),
        "plan_ms": plan,  # features + network + QP, what the agent pays per scan
        "network_ms": net,
        "qp_statuses": dict(statuses),
        "flops_per_plan": flops["total"],  # torch.utils.flop_counter on forward_agent
        "flops_by_stage": flops,
        "flops_analytic": analytic_flops(cfg, n_points, n_neighbours)
        if hasattr(model.point_encoder, "tnet")
        else None,
        "sgemm_gflops_1thread": {"before": sgemm_before, "after": sgemm_after},
        "network_gflops": achieved,
        "fraction_of_sgemm": achieved / sgemm,
        "stages_ms": stages,
        "saliency_ms": saliency,
        "goals": {"plan_p50_ms<=2": plan["p50"] <= 2.0, "fraction_of_sgemm>=0.3": achieved / sgemm >= 0.3},
    }


_MEMORY_CHILD = textwrap.dedent(
    """
    import json, re, sys
    def pss_kib():
        for line in open("/proc/self/smaps_rollup"):
            if line.startswith("Pss:"):
                return int(line.split()[1])
    stages = {"interpreter": pss_kib()}
    import numpy as np
    stages["numpy"] = pss_kib()
    from agent.policy.runtime import LearnedPolicy
    stages["runtime imported (torch)"] = pss_kib()
    policy = LearnedPolicy(sys.argv[1])
    stages["checkpoint loaded"] = pss_kib()
    rng = np.random.default_rng(0)
    n_points, n_plans = int(sys.argv[3]), int(sys.argv[2])
    L, G = policy.message_shape
    msgs = {j: rng.normal(size=(L, G)).astype(np.float32) for j in range(4)}
    for _ in range(n_plans):
        scan = rng.uniform(-4, 4, size=(n_points, 3))
        policy.plan(scan, [1, 0, 0], [0, 0, 1], [1, 0, 0, 0], [9, 0, 0], msgs)
    stages["after plans"] = pss_kib()
    by_mapping = {}
    name = None
    for line in open("/proc/self/smaps"):
        parts = line.split()
        if re.match(r"^[0-9a-f]+-[0-9a-f]+ ", line):
            name = parts[5].rsplit("/", 1)[-1] if len(parts) > 5 else "[anonymous]"
        elif parts and parts[0] == "Pss:":
            by_mapping[name] = by_mapping.get(name, 0) + int(parts[1])
    top = sorted(by_mapping.items(), key=lambda kv: -kv[1])[:12]
    n_torch_modules = sum(1 for m in sys.modules if m == "torch" or m.startswith("torch."))
    out = {"stages_kib": stages, "top_mappings_kib": top, "torch_modules_imported": n_torch_modules}
    print(json.dumps(out))
    """
)


_FORKED_PARENT = textwrap.dedent(
    """
    import json, os, sys
    def pss_kib(pid="self"):
        for line in open(f"/proc/{pid}/smaps_rollup"):
            if line.startswith("Pss:"):
                return int(line.split()[1])
    from agent.preload import preload
    preload("learned")  # what the swarm's fork server imports before it forks agents
    ckpt, n_plans, n_points, n_children = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    children = []
    for k in range(n_children):
        ready_r, ready_w = os.pipe()
        go_r, go_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            for fd in [ready_r, go_w] + [f for _, r, w in children for f in (r, w)]:
                os.close(fd)  # so that only the parent holds each go pipe's write end
            import gc
            import numpy as np
            from agent.policy.runtime import LearnedPolicy
            gc.enable()
            policy = LearnedPolicy(ckpt)
            rng = np.random.default_rng(k)
            L, G = policy.message_shape
            msgs = {j: rng.normal(size=(L, G)).astype(np.float32) for j in range(4)}
            for _ in range(n_plans):
                scan = rng.uniform(-4, 4, size=(n_points, 3))
                policy.plan(scan, [1, 0, 0], [0, 0, 1], [1, 0, 0, 0], [9, 0, 0], msgs)
            os.write(ready_w, b"r")
            os.read(go_r, 1)  # stay alive (sharing pages) until every sibling has been measured
            os._exit(0)
        os.close(ready_w)
        os.close(go_r)
        children.append((pid, ready_r, go_w))
    for _, ready_r, _ in children:
        assert os.read(ready_r, 1) == b"r"
    child_kib = [pss_kib(pid) for pid, _, _ in children]
    parent_kib = pss_kib()
    for pid, _, go_w in children:
        os.close(go_w)
        os.waitpid(pid, 0)
    print(json.dumps({"children_kib": child_kib, "parent_kib": parent_kib}))
    """
)


def bench_memory(
    n_plans: int = 50,
    n_points: int = 1500,
    config: PolicyConfig | None = None,
    forked_counts: tuple[int, ...] = (4, 8),
) -> dict[str, Any]:
    """PSS (MiB) of a fresh subprocess that imports the runtime, loads a checkpoint and plans n_plans
    times, with the PSS after each stage and the largest mappings; and, in the same run, of agents
    forked (as launch/zygote.py forks them) from a parent that imported the runtime, n at a time for
    each n in forked_counts, all alive when measured. Linux only (/proc/<pid>/smaps)."""
    cfg = (config or default_config()).replace(n_points=n_points)
    forked: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = save_checkpoint(Path(tmp) / "policy.pt", PolicyNet(cfg))
        env = child_environment()

        def run_child(script: str, *args: object) -> dict:
            """Run a measuring child to completion; its last stdout line is its JSON report."""
            proc = subprocess.run(
                [sys.executable, "-c", script, *map(str, args)],
                capture_output=True,
                text=True,
                timeout=300,
                env=env,
                cwd=ROOT,
            )
            if proc.returncode != 0:
                raise RuntimeError(
                    f"memory benchmark child failed ({proc.returncode}): {proc.stderr[-2000:]}"
                )
            return json.loads(proc.stdout.strip().splitlines()[-1])

        child = run_child(_MEMORY_CHILD, ckpt, n_plans, n_points)
        for n in forked_counts:
            doc = run_child(_FORKED_PARENT, ckpt, n_plans, n_points, n)
            per_child = sum(doc["children_kib"]) / n / 1024
            forked[str(n)] = {
                "pss_mib_per_agent": per_child,
                "pss_mib_per_agent_with_parent": (sum(doc["children_kib"]) + doc["parent_kib"]) / n / 1024,
                "parent_pss_mib": doc["parent_kib"] / 1024,
            }
    stages = {k: v / 1024 for k, v in child["stages_kib"].items()}
    worst_forked = max((f["pss_mib_per_agent_with_parent"] for f in forked.values()), default=None)
    return {
        "pss_mib": stages["after plans"],
        "pss_mib_by_stage": stages,
        "top_mappings_mib": {name: kib / 1024 for name, kib in child["top_mappings_kib"]},
        "torch_modules_imported": child["torch_modules_imported"],
        "goal_pss<=100MiB": stages["after plans"] <= 100.0,
        # Forked agents (launch/zygote.py): the parent's pages are shared by its n children and itself.
        "forked": forked,
        "goal_forked_pss<=100MiB": worst_forked is not None and worst_forked <= 100.0,
        "n_plans": n_plans,
    }
