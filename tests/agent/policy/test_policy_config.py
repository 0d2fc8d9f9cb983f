"""PolicyConfig: the paper's numbers by default, validation with errors that name the field."""

from __future__ import annotations

import pytest

from agent.policy.config import (
    POINT_ENCODERS,
    ConfigError,
    PolicyConfig,
    crazyflie_config,
    default_config,
)


def test_default_config_is_the_papers_architecture() -> None:
    c = default_config()
    assert c.n_points == 1500
    assert c.pointnet_widths == (64, 128, 256)
    assert c.n_clusters == 51
    assert c.traj_widths == (512, 256, 30)
    assert c.collision_widths == (512, 256)
    assert (c.G, c.K, c.R) == (5, 1, 4.0)
    assert c.v_max == (3.5, 3.5, 3.5) and c.a_max == (20.0, 20.0, 9.6) and c.horizon == 1.0
    assert (c.gnn, c.use_constraint, c.point_encoder) == (True, True, "pointnet_dmon")
    # 51 cluster values + goal, velocity, acceleration (3 each) + quaternion (4) = 64.
    assert c.traj_input_dim == 64
    # L = 5 layers of G = 5 numbers: 25 numbers per drone per tick.
    assert c.n_message_layers * c.G == 25


def test_crazyflie_setting() -> None:
    c = crazyflie_config()
    assert c.v_max == (1.0, 1.0, 1.0) and c.a_max == (2.0, 2.0, 2.0) and c.horizon == 3.0


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"n_points": 0}, "n_points"),
        ({"pointnet_widths": (64, -1)}, "pointnet_widths"),
        ({"pointnet_widths": ()}, "pointnet_widths"),
        ({"n_clusters": 2.5}, "n_clusters"),
        ({"traj_widths": (512, 256, 29)}, "traj_widths"),
        ({"G": 0}, "G"),
        ({"K": 2}, "K"),
        ({"R": -4.0}, "R"),
        ({"R": float("nan")}, "R"),
        ({"v_max": (1.0, 2.0)}, "v_max"),
        ({"a_max": (1.0, 0.0, 1.0)}, "a_max"),
        ({"horizon": 0.0}, "horizon"),
        ({"gnn": "yes"}, "gnn"),
        ({"use_constraint": 1}, "use_constraint"),
        ({"attention_slope": 1.5}, "attention_slope"),
        ({"guide_clearance_m": 0.0}, "guide_clearance_m"),
        ({"guide_clearance_m": float("inf")}, "guide_clearance_m"),
    ],
)
def test_bad_fields_are_rejected_by_name(changes: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=f"PolicyConfig.{field}"):
        PolicyConfig(**changes)


def test_unknown_point_encoder_lists_the_valid_ones() -> None:
    with pytest.raises(ConfigError) as err:
        PolicyConfig(point_encoder="pointnet3")
    for name in POINT_ENCODERS:
        assert name in str(err.value)


def test_ablations_change_the_shapes() -> None:
    assert PolicyConfig(point_encoder="pointnet_maxpool").traj_input_dim == 256 + 13
    assert PolicyConfig(point_encoder="pointnet2_maxpool").traj_input_dim == 256 + 13
    assert PolicyConfig(gnn=False).n_message_layers == 0
    assert PolicyConfig(use_constraint=False).n_message_layers == 3


def test_dict_round_trip_and_unknown_keys() -> None:
    c = default_config().replace(v_max=(1, 2, 3), gnn=False)
    d = c.to_dict()
    assert all(not isinstance(v, tuple) for v in d.values())  # plain types for the safe loader
    assert PolicyConfig.from_dict(d) == c
    with pytest.raises(ConfigError, match="n_pionts"):
        PolicyConfig.from_dict({**d, "n_pionts": 10})


def test_the_guide_clearance_reaches_both_sides_of_the_goal_feature() -> None:
    """The runtime's guide and the training features' guide keep the config's standoff (the two must
    agree, or a model flies a feature it was not trained on); None keeps the guide's default."""
    import numpy as np

    from agent.policy.features import goal_targets
    from agent.policy.model import PolicyNet
    from agent.policy.runtime import LearnedPolicy
    from agent.scan_guide import ScanGuideConfig

    small = {"n_points": 64, "pointnet_widths": (8, 16, 32), "tnet_widths": (8, 16)}
    for clearance, expected in ((None, ScanGuideConfig().clearance_m), (0.4, 0.4)):
        cfg = default_config().replace(goal_source="scan_memory", guide_clearance_m=clearance, **small)
        assert LearnedPolicy.from_model(PolicyNet(cfg)).guide.config.clearance_m == expected
    # A wall 1.5 m ahead with a 0.9 m square hole on the line: the two standoffs aim differently.
    wall = np.array([[1.5, y, z] for y in np.arange(-3, 3.01, 0.05) for z in np.arange(-3, 3.01, 0.05)
                     if abs(y) > 0.45 or abs(z) > 0.45])  # fmt: skip
    goal = np.array([[8.0, 0.0, 0.0]])
    aims = {
        c: goal_targets(
            [wall], goal, default_config().replace(goal_source="scan_guide", guide_clearance_m=c)
        )[0]
        for c in (None, 0.4)
    }
    assert not np.allclose(aims[None], aims[0.4])
