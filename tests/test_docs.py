"""The tracked text files describe the product as it is: no work-log words (session numbers, issue
numbers, "the team"), no links to files the repository does not hold."""

from __future__ import annotations

import fnmatch
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("*.md", "*.py", "*.yaml", "*.toml", "*.cff")

# Files still being rewritten elsewhere, left out of the scan until they are clean. Each entry is a
# glob on the path relative to the repository root; remove an entry once its files pass.
EXCLUDED: tuple[str, ...] = ()  # none: every tracked text file is scanned

ORDINALS = (
    "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|thirteenth"
    "|fourteenth|fifteenth|sixteenth|seventeenth|eighteenth|nineteenth|twentieth"
)
# Only the work-log patterns: a Zenoh session ("the run's session", "another session") is a term of
# the product and stays allowed.
WORK_LOG = re.compile(
    rf"\b(?:{ORDINALS}|\d+(?:st|nd|rd|th))\s+session\b"
    r"|\bsession\s+\d+\b"
    r"|\bissues?\s*#?\d+\b"
    r"|\bthe team\b",
    re.IGNORECASE,
)
MISSING_FILES = re.compile(r"\b(?:DESIGN|ENVIRONMENT)\.md\b")


def tracked_text_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-z", *SCANNED], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    paths = [p for p in out.split("\0") if p]
    return [
        p
        for p in paths
        if not any(fnmatch.fnmatch(p, pattern) for pattern in EXCLUDED) and (ROOT / p).is_file()
    ]


def offending_lines(text: str, pattern: re.Pattern[str]) -> list[str]:
    return [
        f"{number}: {line.strip()[:120]}"
        for number, line in enumerate(text.splitlines(), 1)
        if pattern.search(line)
    ]


@pytest.mark.parametrize(
    "line, flagged",
    [
        ("measured in the Twelfth " + "session", True),
        ('docs, "Iss' + "ue 9 (fourth " + 'session)"', True),
        ("the 3rd " + "session's run", True),
        ("see sess" + "ion 4", True),
        ("fixed by iss" + "ue #12", True),
        ("what the team decided", True),
        ("the router's Zenoh session in router mode", False),
        ("another session with the launcher's credentials", False),
        ("a session per process", False),
    ],
)
def test_work_log_pattern(line: str, flagged: bool) -> None:
    assert bool(WORK_LOG.search(line)) is flagged


def test_tracked_files_hold_no_work_log_words() -> None:
    files = tracked_text_files()
    assert "README.md" in files and "tests/test_docs.py" in files
    found = {}
    for path in files:
        if path == "tests/test_docs.py":
            continue  # this file spells the patterns out
        hits = offending_lines((ROOT / path).read_text(errors="replace"), WORK_LOG)
        if hits:
            found[path] = hits
    assert not found, f"work-log words in tracked files: {found}"


def test_no_links_to_files_not_in_the_repository() -> None:
    found = {}
    for path in tracked_text_files():
        if path == "tests/test_docs.py":
            continue
        hits = offending_lines((ROOT / path).read_text(errors="replace"), MISSING_FILES)
        if hits:
            found[path] = hits
    assert not found, f"citations of files the repository does not hold: {found}"


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_relative_links_in_the_docs_resolve() -> None:
    broken = {}
    for path in tracked_text_files():
        if not path.endswith(".md"):
            continue
        page = ROOT / path
        for target in LINK.findall(page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                broken.setdefault(path, []).append(target)
    assert not broken, f"links to files that do not exist: {broken}"
