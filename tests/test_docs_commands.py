"""Every command the README and the docs pages show is exercised: each `python launch/X.py ...` (or
`.venv/bin/python launch/X.py ...`, `python -m agent ...`) in a fenced shell block names a script that
exists and flags its `--help` lists, and each `make TARGET` names a target of the Makefile."""

from __future__ import annotations

import functools
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# docs/RESULTS.md is the study's write-up (its commands are the study's record, checked by the study).
PAGES = [ROOT / "README.md"] + sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "RESULTS.md")
SHELL_FENCES = {"", "bash", "sh", "shell", "console"}
PYTHON = re.compile(r"^(?:\.venv/bin/)?python3?$")
# A bare lowercase word right after a script names a sub-command (paths and placeholders never match).
SUBCOMMAND = re.compile(r"[a-z][a-z-]*")


def shell_blocks(text: str) -> list[str]:
    """The bodies of the fenced code blocks whose language is a shell (or none)."""
    blocks, body, language = [], None, None
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            if body is None:
                language, body = stripped[3:].strip().lower(), []
            else:
                if language in SHELL_FENCES:
                    blocks.append("\n".join(body))
                body = None
        elif body is not None:
            body.append(line)
    return blocks


def commands(block: str) -> list[str]:
    """One command per logical line: continuations joined, comments and prompts dropped."""
    out = []
    for line in block.replace("\\\n", " ").splitlines():
        line = line.strip().removeprefix("$ ")
        if not line or line.startswith("#"):
            continue
        out.append(re.sub(r"\s+#\s.*$", "", line).strip())
    return out


def documented_commands() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        for block in shell_blocks(page.read_text()):
            for command in commands(block):
                found.append((str(page.relative_to(ROOT)), command))
    return found


def classify(command: str) -> tuple[str, list[str], list[str]] | None:
    """('script', [python args up to the script], the flags) for a Python front end, ('make', [target])
    for a make target, None for anything else (output samples, other tools)."""
    try:
        words = shlex.split(command)
    except ValueError:
        return None
    if len(words) >= 2 and words[0] == "make":
        return ("make", [words[1]], [])
    if len(words) >= 2 and PYTHON.match(words[0]):
        if words[1].startswith("launch/") and words[1].endswith(".py"):
            target, rest = [words[1]], words[2:]
            if rest and SUBCOMMAND.fullmatch(rest[0]):  # `launch/bench.py realtime ...`: its own --help
                target, rest = [*target, rest[0]], rest[1:]
        elif words[1:3] == ["-m", "agent"]:
            target, rest = ["-m", "agent"], words[3:]
        else:
            return None
        flags = sorted({w.split("=", 1)[0] for w in rest if w.startswith("--") and len(w) > 2})
        return ("script", target, flags)
    return None


CHECKED = [
    pytest.param(page, command, id=f"{page}: {command[:70]}")
    for page, command in documented_commands()
    if classify(command) is not None
]


@functools.cache
def help_text(*target: str) -> str:
    if target[0].startswith("launch/"):
        assert (ROOT / target[0]).is_file(), f"{target[0]} does not exist"
    done = subprocess.run(
        [sys.executable, *target, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, f"{' '.join(target)} --help failed: {done.stderr[-2000:]}"
    return done.stdout


@functools.cache
def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z][\w-]*):", text, re.MULTILINE))


def test_the_pages_show_commands() -> None:
    kinds = [classify(command)[0] for _page, command in documented_commands() if classify(command)]
    assert kinds.count("script") >= 20 and "make" in kinds


def test_readme_shows_the_two_commands() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "make run     # sets up .venv (CPU torch), then runs the swarm:" in readme
    assert "make test    # same set-up, then ruff (lint) and the whole test suite (pytest)" in readme


@pytest.mark.parametrize("page, command", CHECKED)
def test_documented_command_exists(page: str, command: str) -> None:
    kind, target, flags = classify(command)
    if kind == "make":
        assert target[0] in make_targets(), f"{page}: make {target[0]}: no such target in the Makefile"
        return
    text = help_text(*target)
    missing = [f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text)]
    assert not missing, f"{page}: `{command}`: {' '.join(target)} --help lists no {', '.join(missing)}"
