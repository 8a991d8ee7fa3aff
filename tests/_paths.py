"""Repository paths for tests at any depth of tests/ (tests/ is on pytest's pythonpath)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHART_YAML = ROOT / "targets" / "reference-100x75" / "chart.yaml"
REFERENCE_TABLE = ROOT / "tables" / "reference.h5"
REFERENCE_PSF = ROOT / "tables" / "reference-psf.h5"
