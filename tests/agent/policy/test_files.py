"""Atomic writes: the old file survives a failed write, no temporary is left, others may read."""

from __future__ import annotations

import json

import pytest

from agent.policy.files import write_atomically, write_json_atomically


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = write_json_atomically(tmp_path / "sub" / "history.json", {"epoch": 1})
    assert json.loads(path.read_text()) == {"epoch": 1}
    assert path.stat().st_mode & 0o777 == 0o644

    def half_then_fail(f):
        f.write(b'{"epoch": ')
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomically(path, half_then_fail)
    assert json.loads(path.read_text()) == {"epoch": 1}
    assert [p.name for p in path.parent.iterdir()] == ["history.json"]
