"""Integer sets as command lines and scenario files write them: `8-15`, `3`, `0,2,5-7`. The one parser
for agent ids (fault partitions, remote hosts) and seeds (evaluation, data collection, training's
checks), and its inverse. Here because comms/faults.py, the lowest user of it, parses partitions.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

_ITEM = re.compile(r"(\d+)(?:-(\d+))?")


def parse_ranges(text: str, what: str = "ids") -> tuple[int, ...]:
    """The non-negative integers `text` lists, sorted, each once. ValueError naming `what`, the bad
    item and the form expected (an empty list, a sign, a range that runs backwards)."""
    values: set[int] = set()
    for item in str(text).split(","):
        item = item.strip()
        m = _ITEM.fullmatch(item)
        if m is None:
            raise ValueError(f"{what}: {item!r} in {text!r} is not a number or a range (e.g. 0,2,5-7)")
        lo, hi = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if hi < lo:
            raise ValueError(f"{what}: range {item!r} in {text!r} runs backwards")
        values.update(range(lo, hi + 1))
    return tuple(sorted(values))


def format_ranges(values: Iterable[int]) -> str:
    """The inverse of parse_ranges, runs as ranges: (8, 9, 10, 12) -> '8-10,12'."""
    out: list[str] = []
    run: list[int] = []
    for v in sorted(set(values)):
        if run and v == run[-1] + 1:
            run.append(v)
            continue
        if run:
            out.append(_run_text(run))
        run = [v]
    if run:
        out.append(_run_text(run))
    return ",".join(out)


def _run_text(run: list[int]) -> str:
    return str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}"
