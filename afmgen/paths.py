"""Locations inside the repository (afmgen runs from an editable install of it)."""

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
TEMPLATE_DIR = REPO_ROOT / "templates"
DEFAULT_MODEL = REPO_ROOT / "models" / "thesis.toml"
GENERATED_DIR = REPO_ROOT / "generated"
