"""Key expressions: builders, wildcards and parsing of the wire contract's keys."""

import pytest
import zenoh

from comms import keys


def test_agent_keys() -> None:
    assert keys.scan(3) == "swarm/3/scan"
    assert keys.layer(3, 1) == "swarm/3/layer1"
    assert keys.layer(12, 5) == "swarm/12/layer5"
    assert keys.traj(0) == "swarm/0/traj"
    assert keys.presence(7) == "swarm/7/alive"
    assert keys.WORLD_CLOCK == "swarm/world/clock"
    assert keys.WORLD_OBSTACLES == "swarm/world/obstacles"


@pytest.mark.parametrize("bad", [-1, True, 1.0, "3", None])
def test_bad_agent_ids(bad: object) -> None:
    with pytest.raises(keys.KeyFormatError, match="agent id"):
        keys.scan(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("k", [0, 6, True])
def test_bad_layer_index(k: object) -> None:
    with pytest.raises(keys.KeyFormatError, match="layer index"):
        keys.layer(1, k)  # type: ignore[arg-type]


def test_parse() -> None:
    assert keys.parse_agent_id("swarm/12/layer3") == 12
    assert keys.parse_agent_id(keys.presence(0)) == 0
    assert keys.parse_layer("swarm/12/layer3") == (12, 3)
    for bad in [
        "swarm/world/clock",
        "swarm/world/alive",
        "swarm/007/scan",
        "swarm/-1/scan",
        "swarm/3/foo",
        "other/3/scan",
        "swarm/3/scan/x",
        "",
    ]:
        with pytest.raises(keys.KeyFormatError, match="not an agent key"):
            keys.parse_agent_id(bad)
    with pytest.raises(keys.KeyFormatError, match="not a layer key"):
        keys.parse_layer("swarm/3/scan")
    with pytest.raises(keys.KeyFormatError, match="outside"):
        keys.parse_layer("swarm/3/layer9")


def test_kind_for_key() -> None:
    assert keys.kind_for_key(keys.scan(1)) == "scan"
    assert keys.kind_for_key(keys.layer(1, 4)) == "layer"
    assert keys.kind_for_key(keys.traj(1)) == "traj"
    assert keys.kind_for_key(keys.WORLD_EVENTS) == "event"
    assert keys.kind_for_key(keys.WORLD_OBSTACLES) == "obstacles"
    assert keys.kind_for_key(keys.LAUNCH_KILLS) == "event"
    with pytest.raises(keys.KeyFormatError):
        keys.parse_agent_id(keys.LAUNCH_KILLS)
    with pytest.raises(keys.KeyFormatError, match="presence"):
        keys.kind_for_key(keys.presence(1))


def test_wildcards_are_valid_zenoh_and_match() -> None:
    def includes(expr: str, key: str) -> bool:
        return zenoh.KeyExpr(expr).includes(zenoh.KeyExpr(key))

    assert includes(keys.ALL_LAYERS, keys.layer(4, 2))
    assert not includes(keys.ALL_LAYERS, keys.scan(4))
    assert includes(keys.layers_of(4), keys.layer(4, 5)) and not includes(keys.layers_of(4), keys.layer(5, 5))
    assert includes(keys.ALL_SCANS, keys.scan(9))
    assert includes(keys.ALL_TRAJS, keys.traj(9))
    assert includes(keys.ALL_PRESENCE, keys.presence(9))
    assert includes(keys.ALL, keys.WORLD_RESULT) and includes(keys.ALL_WORLD, keys.WORLD_POSES)


def test_agent_ids_skips_non_agent_keys():
    alive = [
        "swarm/3/alive",
        "swarm/world/alive",
        "swarm/12/alive",
        "swarm/launch/kills",
        "junk",
        "swarm/07/alive",
    ]
    assert keys.agent_ids(alive) == {3, 12}
