"""The wheel holds every stage and the templates (pyproject's explicit package list)."""

import tomllib

from conftest import ROOT


def test_every_subpackage_and_the_templates_are_packaged():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {"afmgen"} | {f"afmgen.{p.parent.name}" for p in (ROOT / "afmgen").glob("*/__init__.py")}
    assert set(cfg["packages"]) == on_disk | {"afmgen.templates"}
    assert cfg["package-dir"] == {"afmgen.templates": "templates"}
    assert cfg["package-data"]["afmgen.templates"] == ["*.j2"]
    assert sorted(p.name for p in (ROOT / "templates").iterdir()) == sorted(p.name for p in (ROOT / "templates").glob("*.j2"))
