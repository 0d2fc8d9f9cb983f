"""The learned planner as one drone process runs it: load a checkpoint once, then `plan()` per scan.

agent/node.py calls `LearnedPolicy.plan` with the scan, the drone's state and the neighbours' last
messages, publishes `outgoing` on swarm/<id>/layer<k>, and projects q* with agent/projection.py's
Projector (not done here, so the QP can run asynchronously).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from agent.policy.checkpoint import load_checkpoint
from agent.policy.config import GNN_LAYERS, PolicyConfig
from agent.policy.features import present_inputs
from agent.policy.model import PolicyNet
from agent.policy.numpy_layers import NumpyAgentLayers, NumpyPointNet, limit_blas_threads
from agent.policy.pointnet import PointNet
from agent.scan_guide import guide_for

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PolicyOutput:
    q_star: np.ndarray  # (30,) float64, axis-major, ego frame (m): the QP's guess
    g: np.ndarray | None  # (30,) float64 collision coefficients, None for "ours w/o opt"
    outgoing: np.ndarray  # (L, G) float32: row k goes on swarm/<id>/layer<k>
    timings: dict[str, float] = field(default_factory=dict)  # ms: features, network, total
    n_dropped_points: int = 0  # non-finite scan points removed
    n_truncated_points: int = 0  # points beyond n_points (the farthest) left out
    n_rejected_messages: int = 0  # neighbour messages of the wrong shape or not finite, ignored
    goal_target: np.ndarray | None = None  # (3,) ego frame: where the goal feature pointed


def keep_freed_heap_memory() -> bool:
    """Ask glibc to serve the plan's activations (up to 1.5 MB each) from the heap and not give freed
    memory back to the kernel. With glibc's defaults such blocks are mmap'ed and unmapped on every
    plan, and the fresh pages' faults cost about a third of a 1500-point plan. Process-wide; returns
    False (and changes nothing) where there is no glibc mallopt."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # from <malloc.h>
    return bool(mallopt(m_mmap_threshold, 16 << 20)) and bool(mallopt(m_trim_threshold, 64 << 20))


class LearnedPolicy:
    """A PolicyNet on one thread for one drone. Construct from a checkpoint path (or `from_model`).

    Sets torch's intra-op threads to `threads` for the whole process (each drone is its own process
    and N of them share the machine's cores, so one thread each avoids oversubscription).
    """

    def __init__(
        self,
        checkpoint: str | Path,
        threads: int = 1,
        tune_allocator: bool = True,
        goal_source: str | None = None,
        guide_every: int = 1,
        guide_phase: int = 0,
        gnn_layers: str = "torch",
        guide_narrow_m: tuple[float, ...] | None = None,
    ) -> None:
        """goal_source: override the checkpoint's PolicyConfig.goal_source (a diagnostic: what does a
        model trained on one goal feature do when given another?); None keeps the checkpoint's.
        guide_every, guide_phase: the goal feature's guide searches its route on one plan in
        guide_every, at this phase (ScanGuideConfig.route_every, route_phase: a CPU saving); a runtime
        setting, not the checkpoint's (training searches every tick). 1: every plan.
        gnn_layers: "torch" (model.agent_layers, the form every model card was measured with) or
        "numpy" (agent/policy/numpy_layers.py, PointNet included: the same numbers within 1e-5, less
        CPU per plan).
        guide_narrow_m: override the checkpoint's PolicyConfig.guide_narrow_m (None keeps it)."""
        ckpt = load_checkpoint(checkpoint, mapped=True)  # one copy of the weights for all agents
        self._setup(
            ckpt.model,
            threads,
            tune_allocator,
            goal_source,
            guide_every,
            guide_phase,
            gnn_layers,
            guide_narrow_m,
        )
        self.meta = ckpt.meta
        self.checkpoint_path = Path(checkpoint)

    @classmethod
    def from_model(
        cls,
        model: PolicyNet,
        threads: int = 1,
        tune_allocator: bool = True,
        guide_every: int = 1,
        guide_phase: int = 0,
        gnn_layers: str = "torch",
    ) -> LearnedPolicy:
        self = cls.__new__(cls)
        self._setup(
            model,
            threads,
            tune_allocator,
            guide_every=guide_every,
            guide_phase=guide_phase,
            gnn_layers=gnn_layers,
        )
        self.meta = {}
        self.checkpoint_path = None
        return self

    def _setup(
        self,
        model: PolicyNet,
        threads: int,
        tune_allocator: bool,
        goal_source: str | None = None,
        guide_every: int = 1,
        guide_phase: int = 0,
        gnn_layers: str = "torch",
        guide_narrow_m: tuple[float, ...] | None = None,
    ) -> None:
        if gnn_layers not in GNN_LAYERS:
            raise ValueError(f"unknown GNN layers {gnn_layers!r}; valid: {', '.join(GNN_LAYERS)}")
        torch.set_num_threads(threads)
        if not limit_blas_threads(threads):  # numpy's BLAS too: it would spread a product over every core
            log.debug("numpy's BLAS thread count not settable; products may use every core")
        if tune_allocator and not keep_freed_heap_memory():
            log.debug("mallopt not available; plans will page-fault their activations")
        self.model = model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        # "numpy": the GNN layers and heads in numpy, and PointNet where it is the point encoder
        # (agent/policy/numpy_layers.py says why); PointNet++ stays torch.
        self.gnn_layers = gnn_layers
        numpy_form = gnn_layers == "numpy"
        self._numpy_layers = NumpyAgentLayers(self.model) if numpy_form else None
        self._numpy_pointnet = (
            NumpyPointNet(self.model) if numpy_form and isinstance(model.point_encoder, PointNet) else None
        )
        self.config: PolicyConfig = model.config
        if goal_source is not None:
            self.config = self.config.replace(goal_source=goal_source)
        if guide_narrow_m is not None:
            self.config = self.config.replace(guide_narrow_m=tuple(guide_narrow_m))
        # The goal feature's guide (features.goal_targets is its training-side twin), one per drone.
        # Its route rate is this runtime's own setting, kept out of self.config (the checkpoint's).
        self.guide_every, self.guide_phase = int(guide_every), int(guide_phase)
        self.guide = guide_for(
            self.config.goal_source,
            self.config.R,
            clearance_m=self.config.guide_clearance_m,
            route_every=self.guide_every,
            route_phase=self.guide_phase,
            narrow_clearances_m=self.config.guide_narrow_m,
        )

    @property
    def message_shape(self) -> tuple[int, int]:
        """(L, G): what each neighbour must send per tick (L = 0 for "ours w/o GNN")."""
        return (self.config.n_message_layers, self.config.G)

    def _accept(self, messages: Mapping[int, ArrayLike] | None) -> tuple[np.ndarray, int]:
        """The valid neighbour messages stacked (n, L, G) float32, in sender order, and how many were
        not valid (wrong shape, not finite, not numbers)."""
        accepted: dict[int, np.ndarray] = {}
        rejected = 0
        if not messages or self.config.n_message_layers == 0:
            return np.zeros((0, *self.message_shape), np.float32), 0
        shape = self.message_shape
        for sender, value in messages.items():
            try:
                arr = np.asarray(value, dtype=np.float32)
            except (TypeError, ValueError):
                rejected += 1
                continue
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                rejected += 1
                continue
            accepted[int(sender)] = arr
        if not accepted:
            return np.zeros((0, *shape), np.float32), rejected
        return np.stack([accepted[sender] for sender in sorted(accepted)]), rejected

    def plan(
        self,
        scan_points: ArrayLike,
        velocity: ArrayLike,
        acceleration: ArrayLike,
        quaternion: ArrayLike,
        goal_rel: ArrayLike,
        neighbour_messages: Mapping[int, ArrayLike] | None = None,
    ) -> PolicyOutput:
        """One tick of the network (no QP). scan_points (m, 3): world-frame offsets from the drone (m);
        velocity, acceleration (3,) world frame; quaternion (w, x, y, z); goal_rel = goal - position (m);
        neighbour_messages: sender id -> (L, G) from the previous tick (the node keeps only neighbours
        within R). Invalid scan points and messages are dropped and counted, never raised on."""
        t0, c0 = time.perf_counter(), time.thread_time()
        target = np.asarray(goal_rel, float) if self.guide is None else self.guide.aim(scan_points, goal_rel)
        c_guide = time.thread_time()
        # build_observation's numbers without its padded slots (the network never reads them).
        obs = present_inputs(scan_points, velocity, acceleration, quaternion, target, self.config)
        heard, rejected = self._accept(neighbour_messages)
        t1, c1 = time.perf_counter(), time.thread_time()
        # model.forward_agent's two halves: PointNet on the present points, then the GNN layers and
        # heads (in torch, or in numpy).
        if self._numpy_pointnet is not None:
            traj, pooled = self._numpy_pointnet(obs.points)
            c_pointnet = time.thread_time()
        else:
            with torch.inference_mode():
                summary = self.model.summarise_points(torch.from_numpy(obs.points), None)
                c_pointnet = time.thread_time()
                if self._numpy_layers is None:
                    out = self.model.agent_layers(
                        summary, torch.from_numpy(obs.state), torch.from_numpy(heard)
                    )
                    q, g, outgoing = (
                        out.q_star.numpy(),
                        None if out.g is None else out.g.numpy(),
                        out.outgoing.numpy(),
                    )
            traj, pooled = summary.traj.numpy(), summary.pooled.numpy()
        if self._numpy_layers is not None:
            q, g, outgoing = self._numpy_layers(traj, pooled, obs.state, heard)
        t2, c2 = time.perf_counter(), time.thread_time()
        q_star = q.astype(np.float64)
        g = None if g is None else g.astype(np.float64)
        outgoing = np.ascontiguousarray(outgoing, dtype=np.float32)
        t3 = time.perf_counter()
        # Wall times, and this thread's CPU per stage (cpu_*): on a loaded machine the wall times
        # include waiting for a core, the CPU times tell which stage costs what.
        timings = {
            "features": (t1 - t0) * 1e3,
            "network": (t2 - t1) * 1e3,
            "total": (t3 - t0) * 1e3,
            "cpu_guide": (c_guide - c0) * 1e3,
            "cpu_features": (c1 - c_guide) * 1e3,
            "cpu_pointnet": (c_pointnet - c1) * 1e3,
            "cpu_layers": (c2 - c_pointnet) * 1e3,
        }
        return PolicyOutput(q_star, g, outgoing, timings, obs.n_dropped, obs.n_truncated, rejected, target)
