"""The wheel holds every stage and the templates (pyproject's explicit package list)."""

import tomllib

from conftest import ROOT


def _folder(package: str):
    """The folder under templates/ that a package afmgen.templates[.sub] maps to."""
    return ROOT / "templates" / package.removeprefix("afmgen.templates").lstrip(".").replace(".", "/")


def test_every_subpackage_and_the_templates_are_packaged():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {"afmgen"} | {f"afmgen.{p.parent.name}" for p in (ROOT / "afmgen").glob("*/__init__.py")}
    # the templates' folders, as packages mapped from the top-level templates/
    folders = {"afmgen.templates"} | {f"afmgen.templates.{p.name}" for p in (ROOT / "templates").iterdir() if p.is_dir()}
    assert set(cfg["packages"]) == on_disk | folders
    assert cfg["package-dir"] == {"afmgen.templates": "templates"}
    # every file under templates/ is matched by a package-data pattern, so the wheel ships it
    on_disk = sorted(str(p.relative_to(ROOT / "templates")) for p in (ROOT / "templates").rglob("*") if p.is_file())
    shipped = sorted(str(f.relative_to(ROOT / "templates")) for pkg, patterns in cfg["package-data"].items()
                     for pattern in patterns for f in _folder(pkg).glob(pattern))
    assert on_disk == shipped and "fmu/fmi2Functions.c.j2" in shipped
