"""Files the policy side writes for others to read (checkpoints, mission files, manifests, training
histories): written atomically, so a reader sees the old file or the whole new one, never half."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def write_atomically(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call `write(f)` on a temporary file beside `path`, flush and fsync it, make it readable by
    others (mkstemp makes it 0600; these files are meant to be shared), then rename it over `path`.
    On any error the temporary is removed and `path` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json_atomically(path: str | Path, value: object, **dump_options: object) -> Path:
    """`value` as JSON (json.dumps options as given), atomically."""
    import json

    text = json.dumps(value, **dump_options).encode()
    return write_atomically(path, lambda f: f.write(text))


def project_path(text: str | Path) -> str:
    """A path inside the project as relative to its root (what a checkpoint's metadata records: a
    shipped model must not carry the paths of the machine that trained it); anything else as given."""
    path = Path(text)
    if path.is_absolute() and path.is_relative_to(PROJECT_ROOT):
        return str(path.relative_to(PROJECT_ROOT))
    return str(text)
