"""Where the project's files are: the root of the checkout the scripts run from."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
