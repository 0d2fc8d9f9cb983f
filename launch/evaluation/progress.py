"""The progress bar of long runs (evaluations, studies, data collection) and the lines printed above it."""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm


def progress_bar(total: int, desc: str, unit: str, quiet: bool = False) -> tqdm:
    """A progress bar on stderr, off when `quiet` and whenever stderr is not a terminal (a log file, CI,
    a pipe), so that logs keep exactly the per-mission lines they had."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=True if quiet else None,
        dynamic_ncols=True,
    )


def progress_line(bar: tqdm, line: str, file: TextIO | None = None) -> None:
    """A line on `file` (stderr unless given): above the bar when it shows (a plain print would tear
    it), else printed."""
    file = sys.stderr if file is None else file  # looked up per call: tests swap sys.stderr
    if bar.disable:
        print(line, file=file, flush=True)
    else:
        bar.write(line, file=file)
