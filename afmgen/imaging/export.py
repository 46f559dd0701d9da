"""Writing a frame: DIR/scan.gwy (every channel, trace and retrace, and a ``Height``
channel for AFMReader and TopoStats), one .gsf per channel, scan.npz, and scan.png (true
surface, image and error side by side)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from afmgen.files import write_atomic
from afmgen.imaging.gwyddion import gsf_bytes, write_gwy


def _field_geometry(frame) -> dict:
    """Gwyddion's geometry of the frame's fields: the whole extent and the corner [m]
    (pixel centres at xoff + (i + 1/2) dx, yoff + (j + 1/2) dy)."""
    X, Y = frame.size
    return {"xreal": X, "yreal": Y, "xoff": -X / 2, "yoff": -Y / 2}


def fields(frame) -> list[dict]:
    """The frame's channels as Gwyddion fields, trace then retrace, and the dilated true
    surface: ``name``, ``title``, ``unit``, ``data`` (M, N) and the geometry."""
    geo = _field_geometry(frame)
    out = []
    for name, data in frame.channels.items():
        for k, direction in enumerate(("trace", "retrace")):
            out.append({"name": f"{name}_{direction}", "title": f"{frame.titles[name]} ({direction})",
                        "unit": frame.units[name], "data": data[k], **geo})
    out.append({"name": "true_surface", "title": "True surface, dilated by the tip", "unit": "m", "data": frame.truth,
                **geo})
    return out


HEIGHT_TITLE = "Height"  # the channel title AFMReader and TopoStats ask for


def height_field(frame) -> dict:
    """The topography trace again, titled ``Height`` (ASCII, metres): the channel that
    AFMReader's and TopoStats' .gwy loaders look up by that title."""
    return {"name": "height", "title": HEIGHT_TITLE, "unit": "m", "data": frame.channels["topography"][0],
            **_field_geometry(frame)}


def metadata(frame) -> dict[str, str]:
    """The frame's metadata as Gwyddion strings (units in the key names or values)."""
    m = frame.meta
    out = {"afmgen scenario": m["scenario"], "controller": m["controller"], "observer": str(m["observer"]),
           "mode": m["mode"], "model file": m["model_file"], "model sha256": m["model_sha256"],
           "size x [m]": repr(m["size"][0]), "size y [m]": repr(m["size"][1]),
           "pixels": f"{m['pixels'][0]} x {m['pixels'][1]}", "line rate [Hz]": repr(m["line_rate"]),
           "step dt [s]": repr(m["dt"]), "settling [s]": repr(m["settle"]), "tip radius [m]": repr(m["r_t"]),
           "sample": json.dumps(m["sample"], sort_keys=True)}
    out.update({f"metric {k}": repr(v) for k, v in frame.metrics.items()})
    return out


def write(frame, folder: Path) -> list[Path]:
    """Write scan.gwy (the fields, then ``Height``), scan_<channel>.gsf, scan.npz and
    scan.png into ``folder``."""
    folder = Path(folder)
    fl = fields(frame)
    write_gwy(folder / "scan.gwy", [*fl, height_field(frame)], metadata(frame))
    paths = [folder / "scan.gwy"]
    for f in fl:
        path = folder / f"scan_{f['name']}.gsf"
        data = gsf_bytes(f["data"], f["xreal"], f["yreal"], f["xoff"], f["yoff"], "m", f["unit"], f["title"])
        write_atomic(path, lambda fh, d=data: fh.write(d))
        paths.append(path)
    arrays = {f["name"]: f["data"] for f in fl}
    arrays.update({"x": frame.x, "y": frame.y, "material_a_A": frame.material})
    meta = np.array(json.dumps({**frame.meta, "metrics": frame.metrics}, sort_keys=True, default=str))
    write_atomic(folder / "scan.npz", lambda fh: np.savez(fh, **arrays, meta=meta))
    paths.append(folder / "scan.npz")
    paths.append(picture(frame, folder / "scan.png"))
    return paths


def picture(frame, path: Path) -> Path:
    """True surface, image (topography trace) and error side by side, nm and pm, with
    colour bars and a nm scale bar; row 0 (the first line) at the top, as Gwyddion."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    from matplotlib.figure import Figure  # noqa: PLC0415

    X, Y = frame.size
    extent = [-X / 2 * 1e9, X / 2 * 1e9, Y / 2 * 1e9, -Y / 2 * 1e9]  # y grows downwards: first line on top
    err_unit = frame.units["error"]
    scale, label = (1e12, "pm") if err_unit == "m" else (1e12, "pN")
    panels = [("true surface (tip-dilated)", frame.truth * 1e9, "nm"),
              ("image: topography (trace)", frame.channels["topography"][0] * 1e9, "nm"),
              (frame.titles["error"] + " (trace)", frame.channels["error"][0] * scale, label)]
    fig = Figure(figsize=(13, 4.4))
    axes = fig.subplots(1, 3)
    for ax, (title, data, unit) in zip(axes, panels):
        im = ax.imshow(data, extent=extent, cmap="afmhot" if unit == "nm" else "coolwarm", interpolation="nearest",
                       aspect="equal")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x [nm]")
        ax.set_ylabel("y [nm] (first line on top)")
        fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
        quarter = X * 1e9 / 4  # a round length (1, 2 or 5 times a power of ten) up to a quarter of the frame
        bar = max(c * 10.0**e for e in range(-3, 6) for c in (1, 2, 5) if c * 10.0**e <= quarter)
        x0, y0 = extent[0] + 0.05 * X * 1e9, extent[2] - 0.08 * Y * 1e9
        ax.plot([x0, x0 + bar], [y0, y0], color="w" if unit == "nm" else "k", lw=3)
        ax.text(x0 + bar / 2, y0 - 0.03 * Y * 1e9, f"{bar:g} nm", ha="center", va="bottom", fontsize=8,
                color="w" if unit == "nm" else "k")
    m = frame.meta
    fig.suptitle(f"afmgen scan: {m['scenario']} ({m['mode']} mode), sample {m['sample_name']}, "
                 f"{m['pixels'][0]} x {m['pixels'][1]} px, {m['line_rate']:g} Hz lines; RMS height error "
                 f"{frame.metrics['rms_height_error'] * 1e12:.3g} pm", fontsize=10)
    fig.text(0.99, 0.01, f"model {m['model_file']} (sha256 {m['model_sha256'][:12]})", ha="right", fontsize=6, color="0.4")
    fig.tight_layout()
    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    return path


def summary(frame) -> str:
    """The text `afmgen scan` prints."""
    m, k = frame.meta, frame.metrics
    lines = [f"scan {m['scenario']} ({m['controller']}), {m['mode']} mode, sample {m['sample_name']}, "
             f"{m['size'][0]:g} m x {m['size'][1]:g} m, {m['pixels'][0]} x {m['pixels'][1]} px, {m['line_rate']:g} Hz, "
             f"dt = {m['dt']:.4g} s",
             f"RMS height error {k['rms_height_error']:.4g} m, max {k['max_height_error']:.4g} m, "
             f"trace-retrace RMS {k['trace_retrace_rms']:.4g} m"]
    if "step_height" in k:
        lines.append(f"step height {k['step_height']:.5g} m (true {k['step_height_true']:.5g} m), overshoot "
                     f"{k['step_overshoot']:.3g} m, 10-90 % width {k['step_width_10_90'] * 1e9:.3g} nm "
                     f"(true {k['step_width_10_90_true'] * 1e9:.3g} nm)")
    if "material_crosstalk" in k:
        lines.append(f"material crosstalk {k['material_crosstalk']:.4g} m (apparent height change across the boundary)")
    lines.append(f"steps {m['steps']}, wall {m['frame_s']:.2f} s for the frame (loop {m['wall_s']:.2f} s, tip dilation "
                 f"{m['dilation_s']:.2f} s, the rest building or loading the loop and the metrics; files not included)")
    return "\n".join(lines)
