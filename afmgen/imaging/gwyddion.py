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
        import gwyfile  # noqa: PLC0415

        try:
            obj = gwyfile.load(str(path))
        except Exception as exc:  # noqa: BLE001  (gwyfile raises bare exceptions on bad files)
            raise InputError(f"--sample: {path.name}: not a readable .gwy file ({exc})") from None
        keys = sorted(k for k in obj if k.endswith("/data") and k.count("/") == 2)
        if not keys:
            raise InputError(f"--sample: {path.name}: no data field (/N/data) in the .gwy file")
        field = obj[keys[0]]
        data, xreal, yreal = np.asarray(field.data, dtype=float), float(field.xreal), float(field.yreal)
        units = tuple((u.unitstr if u is not None else "") for u in (field.si_unit_xy, field.si_unit_z))
    if units != ("m", "m"):
        raise InputError(f"--sample: {path.name}: the field's units are {units[0] or 'none'} (lateral) and "
                         f"{units[1] or 'none'} (height); a topography in m is needed")
    return data, xreal, yreal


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
