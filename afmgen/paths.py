"""Locations of afmgen's data: the templates (shipped in the wheel as afmgen/templates,
kept at the top of the repository in a checkout), and the repository's model file and
generated/ tree for a checkout."""

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
# an installed wheel has afmgen/templates; a checkout (editable install) has templates/
TEMPLATE_DIR = PACKAGE_DIR / "templates" if (PACKAGE_DIR / "templates").is_dir() else REPO_ROOT / "templates"
DEFAULT_MODEL = REPO_ROOT / "models" / "thesis.toml"
GENERATED_DIR = REPO_ROOT / "generated"
