"""Gwyddion files: .gwy through the ``gwyfile`` package, and the Gwyddion Simple Field
format .gsf, written and read after its published description (a text header of
``Key = Value`` lines opened by ``Gwyddion Simple Field 1.0``, NUL-padded to a multiple of
4 bytes, then XRes x YRes little-endian float32 values, row by row).

Orientation: row 0 of every field is the first scan line (the smallest y of the frame),
column 0 its left end (the smallest x). Gwyddion draws row 0 at the top with y growing
downwards, so the image appears as the frame was scanned: first line on top.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from afmgen.errors import InputError
from afmgen.files import write_atomic

GSF_MAGIC = b"Gwyddion Simple Field 1.0\n"


def gsf_bytes(data: np.ndarray, xreal: float, yreal: float, xoff: float = 0.0, yoff: float = 0.0,
              xy_unit: str = "m", z_unit: str = "m", title: str = "") -> bytes:
    """A .gsf file of ``data`` (ny, nx): physical size xreal, yreal [xy_unit] of the whole
    field, its origin xoff, yoff, and the value unit."""
    ny, nx = data.shape
    lines = [f"XRes = {nx}", f"YRes = {ny}", f"XReal = {xreal!r}", f"YReal = {yreal!r}", f"XOffset = {xoff!r}",
             f"YOffset = {yoff!r}", f"XYUnits = {xy_unit}", f"ZUnits = {z_unit}"]
    if title:
        lines.append(f"Title = {title}")
    head = GSF_MAGIC + ("\n".join(lines) + "\n").encode("utf-8")
    head += b"\0" * (4 - len(head) % 4)  # at least one NUL, to a multiple of 4
    return head + np.ascontiguousarray(data, dtype="<f4").tobytes()


def read_gsf(path: Path) -> dict:
    """The field of a .gsf file: ``data`` (ny, nx) float64 and its header keys."""
    raw = path.read_bytes()
    if not raw.startswith(GSF_MAGIC):
        raise InputError(f"--sample: {path.name}: not a Gwyddion Simple Field file (no 'Gwyddion Simple Field 1.0' line)")
    end = raw.find(b"\0")
    if end < 0:
        raise InputError(f"--sample: {path.name}: the .gsf header has no NUL padding")
    head = {}
    for line in raw[len(GSF_MAGIC):end].decode("utf-8", "replace").splitlines():
        key, eq, value = line.partition("=")
        if eq:
            head[key.strip()] = value.strip()
    try:
        nx, ny = int(head["XRes"]), int(head["YRes"])
    except (KeyError, ValueError):
        raise InputError(f"--sample: {path.name}: the .gsf header needs integer XRes and YRes") from None
    start = end + (4 - end % 4)
    body = raw[start : start + 4 * nx * ny]
    if len(body) != 4 * nx * ny:
        raise InputError(f"--sample: {path.name}: {len(body) // 4} values for XRes x YRes = {nx * ny}")
    data = np.frombuffer(body, dtype="<f4").reshape(ny, nx).astype(float)
    return {"data": data, "xreal": float(head.get("XReal", nx)), "yreal": float(head.get("YReal", ny)),
            "xoff": float(head.get("XOffset", 0.0)), "yoff": float(head.get("YOffset", 0.0)),
            "xy_unit": head.get("XYUnits", ""), "z_unit": head.get("ZUnits", ""), "title": head.get("Title", "")}


def read_field(path: Path) -> tuple[np.ndarray, float, float]:
    """(height (ny, nx) [m], xreal [m], yreal [m]) of the first data field of a .gwy or
    .gsf file; its units must be metres."""
    if path.suffix.lower() == ".gsf":
        f = read_gsf(path)
        units = (f["xy_unit"], f["z_unit"])
        data, xreal, yreal = f["data"], f["xreal"], f["yreal"]
    else:
        data, xreal, yreal, units = _read_gwy_field(path)
    if units != ("m", "m"):
        raise InputError(f"--sample: {path.name}: the field's units are {units[0] or 'none'} (lateral) and "
                         f"{units[1] or 'none'} (height); a topography in m is needed")
    return data, xreal, yreal


GWY_MAGIC = b"GWYP"


def gwy_problem(raw: bytes) -> str | None:
    """What makes ``raw`` unreadable as a .gwy file, before it is parsed (None if nothing
    shows): the GWYP signature, then the top container's name and byte count, which a
    truncated copy no longer holds."""
    if not raw.startswith(GWY_MAGIC):
        return "not a Gwyddion .gwy file: it does not begin with the GWYP signature"
    end = raw.find(b"\0", 4, 4 + 256)
    if end < 0 and b"GwyContainer".startswith(raw[4:]):
        return f"the file is cut short: {len(raw)} bytes end inside its header"
    if end < 0 or raw[4:end] != b"GwyContainer":
        return "a damaged .gwy file: no GwyContainer after the GWYP signature"
    if len(raw) < end + 5:
        return f"the file is cut short: {len(raw)} bytes end inside its header"
    need = end + 5 + int.from_bytes(raw[end + 1 : end + 5], "little")
    if len(raw) < need:
        return f"the file is cut short: {len(raw)} bytes of the {need} its header announces (an incomplete copy?)"
    return None


def _read_gwy_field(path: Path) -> tuple[np.ndarray, float, float, tuple[str, str]]:
    """(height (ny, nx), xreal, yreal, (lateral unit, height unit)) of the first data field
    (/N/data, the smallest N) of a .gwy file; InputError saying what is wrong with a file
    that is not one, is cut short or holds a damaged field."""
    import gwyfile  # noqa: PLC0415

    def bad(what: str) -> InputError:
        return InputError(f"--sample: {path.name}: {what}")

    raw = path.read_bytes()
    problem = gwy_problem(raw)
    if problem:
        raise bad(problem)
    try:
        obj = gwyfile.objects.GwyContainer.frombuffer(raw[4:])
    except Exception as exc:  # noqa: BLE001  (gwyfile raises bare errors, often without a message, on bad bytes)
        raise bad(f"a damaged .gwy file, its contents cannot be parsed ({type(exc).__name__}"
                  f"{': ' + str(exc) if str(exc) else ''})") from None
    keys = sorted((k for k in obj if k.endswith("/data") and k.count("/") == 2 and k.split("/")[1].isdigit()),
                  key=lambda k: int(k.split("/")[1]))
    if not keys:
        raise bad("no data field (/N/data) in the .gwy file")
    field = obj[keys[0]]
    if not isinstance(field, gwyfile.objects.GwyDataField):
        raise bad(f"{keys[0]} is not a data field (GwyDataField) in the .gwy file")
    try:
        xres, yres, values = int(field["xres"]), int(field["yres"]), np.asarray(field["data"], dtype=float)
        xreal, yreal = float(field["xreal"]), float(field["yreal"])
    except (KeyError, TypeError, ValueError):
        raise bad(f"the data field {keys[0]} lacks xres, yres, xreal, yreal or its data") from None
    if xres < 1 or yres < 1 or values.size != xres * yres:
        raise bad(f"the data field {keys[0]} holds {values.size} values for xres x yres = {xres} x {yres} "
                  f"(a damaged or incomplete file)")
    if not (math.isfinite(xreal) and math.isfinite(yreal) and xreal > 0 and yreal > 0):
        raise bad(f"the data field {keys[0]} has a physical size xreal x yreal = {xreal:g} x {yreal:g}; both must be "
                  f"finite and > 0 (m)")
    units = tuple((u.unitstr if u is not None else "") for u in (field.si_unit_xy, field.si_unit_z))
    return values.reshape(yres, xres), xreal, yreal, units


def write_gwy(path: Path, channels: list[dict], meta: dict[str, str]) -> None:
    """A .gwy file with one data field per channel (``data`` (ny, nx), ``title``, ``unit``,
    and the field's ``xreal``, ``yreal``, ``xoff``, ``yoff`` [m]) and the metadata strings
    ``meta`` attached to every channel."""
    from gwyfile.objects import GwyContainer, GwyDataField, GwySIUnit  # noqa: PLC0415

    obj = GwyContainer()
    for n, ch in enumerate(channels):
        obj[f"/{n}/data"] = GwyDataField(np.ascontiguousarray(ch["data"], dtype=float), xreal=ch["xreal"],
                                         yreal=ch["yreal"], xoff=ch["xoff"], yoff=ch["yoff"],
                                         si_unit_xy=GwySIUnit(unitstr="m"), si_unit_z=GwySIUnit(unitstr=ch["unit"]))
        obj[f"/{n}/data/title"] = ch["title"]
        obj[f"/{n}/meta"] = GwyContainer({k: str(v) for k, v in meta.items()})

    def dump(fh):
        buf = io.BytesIO()
        obj.tofile(buf)
        fh.write(buf.getvalue())

    write_atomic(path, dump)
