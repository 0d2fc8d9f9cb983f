"""Session options and flags, router endpoint discovery."""

from __future__ import annotations

import argparse
import json
import re

import pytest

from comms.session import DEFAULT_LEASE_MS, Router, ZenohOptions, add_zenoh_args, open_session


def parse(argv: list[str]) -> ZenohOptions:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return ZenohOptions.from_args(parser.parse_args(argv))


def test_flags_defaults_and_round_trip() -> None:
    o = parse([])
    assert o == ZenohOptions() and o.lease_ms == DEFAULT_LEASE_MS and o.listen == ["tcp/127.0.0.1:0"]
    o = parse(
        [
            "--connect",
            "tcp/127.0.0.1:7447",
            "--connect",
            "tcp/127.0.0.1:7448",
            "--lease-ms",
            "2000",
            "--listen",
            "tcp/127.0.0.1:9000",
            "--zenoh-mode",
            "client",
        ]
    )
    assert o.connect == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"] and o.lease_ms == 2000
    assert o.mode == "client" and o.listen == ["tcp/127.0.0.1:9000"]
    assert parse(o.to_argv()) == o


def test_options_are_checked() -> None:
    with pytest.raises(ValueError, match="mode"):
        ZenohOptions(mode="router")
    with pytest.raises(ValueError, match="lease_ms"):
        ZenohOptions(lease_ms=10)


def test_config_is_loopback_only() -> None:
    conf = ZenohOptions(connect=["tcp/127.0.0.1:7447"]).to_config("agent-3")
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == DEFAULT_LEASE_MS
    assert json.loads(conf.get_json("metadata")) == {"name": "agent-3"}


def test_config_file_is_the_base_and_flags_win(tmp_path: object) -> None:
    path = tmp_path / "z.json5"  # type: ignore[operator]
    path.write_text(
        "{ scouting: { multicast: { enabled: true } }, transport: { link: { tx: { lease: 5000 } } } }"
    )
    conf = ZenohOptions(config_path=str(path), lease_ms=1500).to_config()
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True  # the file asked for it
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500


def test_router_endpoint_and_peer_connects() -> None:
    with Router() as r:
        assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", r.endpoint) and not r.endpoint.endswith(":0")
        s = open_session(r.options())
        try:
            assert [str(z) for z in s.info.routers_zid()] == [str(r.session.zid())]
        finally:
            s.close()
    assert r.session.is_closed()
