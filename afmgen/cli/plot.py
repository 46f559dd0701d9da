"""``afmgen plot``: the standard panels of a saved run, or a sweep's standard views."""

from __future__ import annotations

from pathlib import Path

from afmgen.cli.common import OUT, Command, check_file_out, check_writable
from afmgen.cli.sweep import AXIS_CHOICES
from afmgen.errors import InputError


def add_arguments(pl) -> None:
    pl.add_argument("run", metavar="RUN.npz|DIR", help="a run written by `afmgen simulate --out`, or a sweep's folder "
                                                      "(`afmgen sweep --out DIR`: its standard views into DIR/figures)")
    pl.add_argument("--window", metavar="T0,T1", help="show only t in [T0, T1] seconds")
    pl.add_argument("--channels", metavar="LIST",
                    help="comma-separated panels: tip,piezo,error,u,force,estimates (default: all the run has)")
    pl.add_argument("--axis", choices=AXIS_CHOICES,
                    help="a sweep's folder: what per-axis metrics (settling time, peaks, ...) show: one axis, x, y "
                         "or z (figures named with it), or max, the largest of the three (default)")


def _plot_sweep(args) -> int:
    from afmgen.sweep.plot import figures  # noqa: PLC0415
    from afmgen.sweep.store import load  # noqa: PLC0415

    for name, value in (("--window", args.window), ("--channels", args.channels), ("--out", args.out)):
        if value is not None:
            raise InputError(f"{name}: applies to a saved run, not to a sweep's folder")
    ds = load(args.run)
    check_writable(Path(args.run), "RUN")
    for path in figures(ds, args.run, axis=args.axis or "max"):
        print(f"wrote {path}")
    return 0


def run(args) -> int:
    from afmgen.report.plot import check_plot_out, default_out, plot  # noqa: PLC0415

    if Path(args.run).is_dir():
        return _plot_sweep(args)
    if args.axis is not None:
        raise InputError("--axis: applies to a sweep's folder (`afmgen sweep --out DIR`), not to a saved run")
    out = default_out(args.run) if args.out is None else args.out
    check_file_out(out)
    out = check_plot_out(out)
    check_writable(Path(out).parent, "--out")
    path = plot(args.run, window=args.window, channels=args.channels, out=args.out)
    print(f"wrote {path}")
    return 0


COMMAND = Command("plot", "the standard panels of a saved run (.npz), PNG", run, add_arguments, parents=(OUT,),
                  out="the image to write, a .png (default: RUN with the suffix .png)")
