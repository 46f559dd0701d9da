"""The wheel holds every stage and the templates (pyproject's explicit package list)."""

import tomllib

from conftest import ROOT


def test_every_subpackage_and_the_templates_are_packaged():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {"afmgen"} | {f"afmgen.{p.parent.name}" for p in (ROOT / "afmgen").glob("*/__init__.py")}
    assert set(cfg["packages"]) == on_disk | {"afmgen.templates"}
    assert cfg["package-dir"] == {"afmgen.templates": "templates"}
    assert cfg["package-data"]["afmgen.templates"] == ["*.j2", "fmu/*.j2"]
    # every file under templates/ is matched by a package-data pattern, so the wheel ships it
    on_disk = sorted(str(p.relative_to(ROOT / "templates")) for p in (ROOT / "templates").rglob("*") if p.is_file())
    shipped = sorted({str(p.relative_to(ROOT / "templates")) for pat in cfg["package-data"]["afmgen.templates"]
                      for p in (ROOT / "templates").glob(pat)})
    assert on_disk == shipped and "fmu/fmi2Functions.c.j2" in shipped
