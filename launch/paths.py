"""Where the project's files are: the root of the checkout the scripts run from, and its folders."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
MODELS = ROOT / "models"
