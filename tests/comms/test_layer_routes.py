"""Layer routes over a real loopback router: an agent hears the layer messages of the drones the poses put
within reach only, keeps a drone between reach and release, drops it beyond, and hears everyone while
the start-up wildcard is up."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from comms_testutil import settle

from comms import keys
from comms.layer_routes import LayerRoutes, RouteConfig


def layer_msg(tick: int) -> dict[str, Any]:
    return {"tick": tick, "position": np.zeros(3), "features": np.full(4, tick, np.float32)}


def poses(*x: float) -> tuple[np.ndarray, np.ndarray]:
    """Drone i at (x[i], 0, 0); drone 0 is the listening agent."""
    return np.arange(len(x)), np.array([[xi, 0.0, 0.0] for xi in x])


def test_routes_follow_the_poses(make_bus: Any) -> None:
    sender, listener = make_bus("sender"), make_bus("listener")
    heard: list[tuple[int, int]] = []
    routes = LayerRoutes(
        listener,
        0,
        lambda key, msg: heard.append((keys.parse_layer(key)[0], msg["tick"])),
        RouteConfig(reach_m=5.0, release_m=8.0, handover_ticks=2),
    )
    settle()

    def send_round(tick: int) -> set[int]:
        """Drones 1-3 publish layer 1 of `tick`; the senders the listener heard it from."""
        heard.clear()
        for j in (1, 2, 3):
            sender.publish("layer", keys.layer(j, 1), layer_msg(tick))
        settle()  # let everything that will arrive arrive
        return {j for j, t in heard if t == tick}

    assert send_round(0) == {1, 2, 3}  # start-up: the wildcard hears everyone
    before = time.monotonic()
    routes.follow(0, *poses(0.0, 3.0, 10.0, 6.0))  # 1 within reach, 2 beyond release, 3 between
    assert routes.routed() == {1} and routes.wildcard_up
    first = routes.routed_since()[1]
    assert before <= first <= time.monotonic()
    settle()
    routes.follow(1, *poses(0.0, 3.0, 10.0, 6.0))
    assert routes.wildcard_up  # one tick of routes only
    routes.follow(2, *poses(0.0, 3.0, 10.0, 4.0))  # 3 closes in; the wildcard goes
    assert routes.routed() == {1, 3} and not routes.wildcard_up
    since = routes.routed_since()
    assert since[1] == first < since[3]  # each route's own declaration time, kept while it stands
    settle()
    assert send_round(3) == {1, 3}
    routes.follow(3, *poses(0.0, 7.0, 10.0, 9.0))  # 1 between reach and release: kept; 3 beyond: dropped
    assert routes.routed() == {1} and set(routes.routed_since()) == {1}
    settle()
    assert send_round(4) == {1}
    assert routes.declared == 2 and routes.released == 1
    routes.close()
    settle()
    assert send_round(5) == set()


def test_route_config_from_the_drones_limits() -> None:
    config = RouteConfig.for_drones(4.0, [3.5, 3.5, 3.5], 1 / 15)
    # Two drones head-on at 6.06 m/s close 0.81 m a tick: two ticks of that and half a metre beyond R.
    assert config.reach_m == pytest.approx(4.0 + 2 * 2 * np.sqrt(3 * 3.5**2) / 15 + 0.5)
    assert config.release_m == pytest.approx(2 * config.reach_m - 4.0)
    with pytest.raises(ValueError, match="release_m"):
        RouteConfig(reach_m=5.0, release_m=4.0)
    with pytest.raises(ValueError, match="reach_m"):
        RouteConfig(reach_m=float("nan"), release_m=4.0)
