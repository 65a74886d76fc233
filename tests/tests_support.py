"""Paths the cross-service tests share."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEMOS = REPO / "services" / "solver" / "rndf_solver" / "demos"
