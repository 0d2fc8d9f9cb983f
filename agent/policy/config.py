"""Typed configuration of the learned policy (architecture, limits, ablation switches).

One frozen dataclass, `PolicyConfig`, built by `default_config()` (the paper's kinematic setting) or
`crazyflie_config()`, validated on construction, and stored inside every checkpoint.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from agent.scan_guide import GOAL_SOURCES

# How the runtime computes the network after the features (LearnedPolicy's gnn_layers): "torch" is
# model.summarise_points + agent_layers, "numpy" agent/policy/numpy_layers.py (the GNN layers and
# heads, and PointNet where it is the point encoder). Kept here, free of torch, for the CLIs.
GNN_LAYERS = ("torch", "numpy")

Q_BASES = ("velocity", "goal")  # PolicyConfig.q_base

# Ablations of the paper's Sec. EXPERIMENTS, by the name used in the config.
POINT_ENCODERS = ("pointnet_dmon", "pointnet_maxpool", "pointnet2_maxpool")


# The localisation vector appended to the point-cloud summary: goal (3), velocity (3), desired
# acceleration (3), quaternion (4). With 51 cluster values this makes the paper's 64.
STATE_SIZE = 13
Q_SIZE = 30  # 10 control points per axis, axis-major (docs/INTERFACES.md)


class ConfigError(ValueError):
    """A PolicyConfig field has a bad value; the message names the field."""


def _positive_int_tuple(name: str, value: Any) -> tuple[int, ...]:
    try:
        items = tuple(value)
    except TypeError:
        raise ConfigError(f"PolicyConfig.{name} must be a sequence of positive ints, got {value!r}") from None
    if not items or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in items):
        raise ConfigError(f"PolicyConfig.{name} must be a non-empty sequence of positive ints, got {value!r}")
    return items


def _positive_float_triple(name: str, value: Any) -> tuple[float, float, float]:
    try:
        items = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"PolicyConfig.{name} must be 3 positive numbers, got {value!r}") from None
    if len(items) != 3 or not all(math.isfinite(v) and v > 0 for v in items):
        raise ConfigError(f"PolicyConfig.{name} must be 3 positive finite numbers, got {value!r}")
    return items  # type: ignore[return-value]


def _positive_int(name: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ConfigError(f"PolicyConfig.{name} must be a positive int, got {value!r}")
    return value


def _positive_float(name: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"PolicyConfig.{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(out) and out > 0):
        raise ConfigError(f"PolicyConfig.{name} must be a positive finite number, got {value!r}")
    return out


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture and limits of PolicyNet. Symbols are the paper's (Sec. METHOD).

    Point clouds are in units of R after feature normalisation (features.py), so the radii of the
    point graphs below are fractions of R.
    """

    n_points: int = 1500  # m: fixed number of point slots (pad / mask below, keep nearest above)
    pointnet_widths: tuple[int, ...] = (64, 128, 256)  # kernel-1 convolutions after the T-Net
    tnet_widths: tuple[int, ...] = (64, 128)  # the small 3x3 transformation network's convolutions
    tnet_fc_widths: tuple[int, ...] = (64,)  # its fully connected layers before the 9 outputs
    n_clusters: int = 51  # DMoN clusters; 51 values + 13 of STATE_SIZE = 64
    dmon_graph_radius: float = 0.1  # proximity graph of the DMoN losses, in units of R (0.4 m at R = 4)
    traj_widths: tuple[int, ...] = (512, 256, 30)  # trajectory-branch GNN filters; the last is q*
    collision_widths: tuple[int, ...] = (512, 256)  # collision-branch GNN filters, then a head to g
    G: int = 5  # encoded message size per layer (e_theta: F -> G)
    K: int = 1  # filter taps of eq. (4)-(6); only K = 1 has unit-delay semantics implemented
    R: float = 4.0  # sensing and communication radius, m
    codec_hidden: int = 64  # hidden width of the encoder / decoder MLPs e_theta, d_theta
    self_through_codec: bool = False  # True: the k = 0 term is d(e(x)) H_0 as eq. (6) prints it
    attention_slope: float = 0.2  # LeakyReLU slope of the MAGAT attention scores
    v_max: tuple[float, float, float] = (3.5, 3.5, 3.5)  # m/s per axis
    a_max: tuple[float, float, float] = (20.0, 20.0, 9.6)  # m/s^2 per axis
    horizon: float = 1.0  # t_f, s
    # q* = q_scale * (trajectory branch output) + (constant-velocity flight from the current state when
    # q_residual): the branch then learns how far to deviate from going on as now, in units of
    # q_scale metres, instead of whole trajectories in metres from a ~0.1 initial output. (1.0, False)
    # is the paper's plain output.
    q_scale: float = 1.0
    q_residual: bool = False
    # What q_residual adds, one of Q_BASES: "velocity" (above) or "goal", the straight ramp of control
    # points from the drone to its goal feature (the `direct` planner's guess beyond reach): with the
    # scan guide's aim as the goal feature, an untrained branch flies like `direct` along the guide (12/20
    # forest-d10-n8 test missions in the corridor) and training learns the expert's corrections.
    q_base: str = "velocity"
    # With q_base "goal": within this many metres of the goal the branch's authority fades linearly to
    # zero, so the plan ends on the goal itself (0: no fade). Measured on an earlier round-0
    # model: of four drones examined that timed out, two hovered 0.4-0.7 m from their goal for the
    # last 20 s (the tolerance is 0.3 m) with the residual holding them off it.
    q_goal_fade_m: float = 0.0
    # False: the network does not read the drone's acceleration nor its attitude (a function of the
    # acceleration in the kinematic setting); they are zeroed at its input. In the expert's data they
    # carry the expert's manoeuvre already under way, which lets a cloned policy copy it instead of
    # reading the scan (models/forest-d10-n8.md). The projection still pins the trajectory to them.
    use_acceleration: bool = True
    gnn: bool = True  # False: "ours w/o GNN", plain MLP layers, nothing is communicated
    use_constraint: bool = True  # False: "ours w/o opt", no collision branch and no g row in the QP
    point_encoder: str = "pointnet_dmon"  # one of POINT_ENCODERS
    # One of GOAL_SOURCES. "scan_guide": the network's goal input is the scan guide's local goal, the
    # point the data-collection expert's sensed guide also heads for (docs/decisions.md).
    goal_source: str = "straight"
    # The scan guide's standoff from every return (ScanGuideConfig.clearance_m) for the goal feature;
    # None: the guide's default, 0.6 m, the standoff of the kinematic drone's corridor (0.3 m at share
    # 0.5). A corridor sized for the Crazyflie (0.2 m, twice its 0.1 m radius, at share 0.5) wants 0.4 m
    # (measured with `direct`; no model trained with it yet).
    guide_clearance_m: float | None = None
    # The narrower standoffs the guide falls back on in a passage narrower than guide_clearance_m
    # (ScanGuideConfig.narrow_clearances_m); empty: none.
    guide_narrow_m: tuple[float, ...] = ()
    # PointNet++ ablation ("PointNet++ with max pooling"): one set abstraction then a global one.
    pointnet2_centroids: int = 128
    pointnet2_radius: float = 0.2  # ball-query radius, units of R
    pointnet2_samples: int = 32
    pointnet2_widths: tuple[int, ...] = (64, 128, 256)  # local MLP (all but last), global MLP (last)

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise in place once
        set_(self, "n_points", _positive_int("n_points", self.n_points))
        set_(self, "pointnet_widths", _positive_int_tuple("pointnet_widths", self.pointnet_widths))
        set_(self, "tnet_widths", _positive_int_tuple("tnet_widths", self.tnet_widths))
        set_(self, "tnet_fc_widths", _positive_int_tuple("tnet_fc_widths", self.tnet_fc_widths))
        set_(self, "n_clusters", _positive_int("n_clusters", self.n_clusters))
        set_(self, "dmon_graph_radius", _positive_float("dmon_graph_radius", self.dmon_graph_radius))
        set_(self, "traj_widths", _positive_int_tuple("traj_widths", self.traj_widths))
        set_(self, "collision_widths", _positive_int_tuple("collision_widths", self.collision_widths))
        set_(self, "G", _positive_int("G", self.G))
        set_(self, "K", _positive_int("K", self.K))
        set_(self, "R", _positive_float("R", self.R))
        set_(self, "codec_hidden", _positive_int("codec_hidden", self.codec_hidden))
        set_(self, "attention_slope", float(self.attention_slope))
        set_(self, "v_max", _positive_float_triple("v_max", self.v_max))
        set_(self, "a_max", _positive_float_triple("a_max", self.a_max))
        set_(self, "horizon", _positive_float("horizon", self.horizon))
        set_(self, "q_scale", _positive_float("q_scale", self.q_scale))
        set_(self, "pointnet2_centroids", _positive_int("pointnet2_centroids", self.pointnet2_centroids))
        set_(self, "pointnet2_radius", _positive_float("pointnet2_radius", self.pointnet2_radius))
        set_(self, "pointnet2_samples", _positive_int("pointnet2_samples", self.pointnet2_samples))
        set_(self, "pointnet2_widths", _positive_int_tuple("pointnet2_widths", self.pointnet2_widths))
        for name in ("gnn", "use_constraint", "self_through_codec", "q_residual", "use_acceleration"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"PolicyConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if self.point_encoder not in POINT_ENCODERS:
            raise ConfigError(
                f"PolicyConfig.point_encoder {self.point_encoder!r} is not one of {', '.join(POINT_ENCODERS)}"
            )
        if not (math.isfinite(self.q_goal_fade_m) and self.q_goal_fade_m >= 0):
            raise ConfigError(f"PolicyConfig.q_goal_fade_m must be >= 0 metres, got {self.q_goal_fade_m!r}")
        set_(self, "q_goal_fade_m", float(self.q_goal_fade_m))
        if self.guide_clearance_m is not None:
            set_(self, "guide_clearance_m", _positive_float("guide_clearance_m", self.guide_clearance_m))
        set_(self, "guide_narrow_m", tuple(_positive_float("guide_narrow_m", c) for c in self.guide_narrow_m))
        if self.q_base not in Q_BASES:
            raise ConfigError(f"PolicyConfig.q_base {self.q_base!r} is not one of {', '.join(Q_BASES)}")
        if self.goal_source not in GOAL_SOURCES:
            raise ConfigError(
                f"PolicyConfig.goal_source {self.goal_source!r} is not one of {', '.join(GOAL_SOURCES)}"
            )
        if self.traj_widths[-1] != Q_SIZE:
            raise ConfigError(
                f"PolicyConfig.traj_widths must end with {Q_SIZE} (q has 10 control points x 3 axes), "
                f"got {self.traj_widths}"
            )
        if self.K != 1:
            raise ConfigError(
                f"PolicyConfig.K = {self.K}: only K = 1 (the paper's value) is implemented; longer filters "
                "need multi-hop delayed messages"
            )
        if not (0.0 <= self.attention_slope < 1.0):
            raise ConfigError(f"PolicyConfig.attention_slope must be in [0, 1), got {self.attention_slope}")
        if len(self.pointnet2_widths) < 2:
            raise ConfigError("PolicyConfig.pointnet2_widths needs a local MLP and a global width (>= 2)")
        pn2 = self.point_encoder == "pointnet2_maxpool"
        if pn2 and self.pointnet2_widths[-1] != self.pointnet_widths[-1]:
            raise ConfigError(
                "PolicyConfig.pointnet2_widths must end with the same width as pointnet_widths "
                f"({self.pointnet_widths[-1]}), got {self.pointnet2_widths}"
            )

    @property
    def point_feature_dim(self) -> int:
        return self.pointnet_widths[-1]

    @property
    def traj_input_dim(self) -> int:
        """Width of the trajectory branch's input: 51 cluster values + 13 = 64, or pooled + 13."""
        if self.point_encoder == "pointnet_dmon":
            return self.n_clusters + STATE_SIZE
        return self.point_feature_dim + STATE_SIZE

    @property
    def n_message_layers(self) -> int:
        """L: GNN layers that send a message each tick (3 trajectory + 2 collision = 5 by default)."""
        if not self.gnn:
            return 0
        return len(self.traj_widths) + (len(self.collision_widths) if self.use_constraint else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (lists, floats, strings), safe for torch.load(weights_only=True)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyConfig:
        """Inverse of to_dict; unknown keys are an error (no silent typos)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a PolicyConfig must be read from a mapping, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown PolicyConfig field(s) {unknown}; valid fields: {sorted(known)}")
        return cls(**dict(data))

    def replace(self, **changes: Any) -> PolicyConfig:
        return dataclasses.replace(self, **changes)


def default_config() -> PolicyConfig:
    """The paper's architecture in its kinematic setting (v_max 3.5 m/s, a_max [20, 20, 9.6], t_f = 1 s)."""
    return PolicyConfig()


def crazyflie_config() -> PolicyConfig:
    """The paper's Crazyflie physics setting (v_max 1 m/s, a_max 2 m/s^2, t_f = 3 s)."""
    return PolicyConfig(v_max=(1.0, 1.0, 1.0), a_max=(2.0, 2.0, 2.0), horizon=3.0)
