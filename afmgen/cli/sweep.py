"""``afmgen sweep``: a scenario's loop over a grid or a Monte Carlo sample of parameters
(docs/sweep.md)."""

from __future__ import annotations

import gc
import sys

from afmgen.cli.common import INTERRUPTED, OUT_REQUIRED, Command, out_folder, parent, positive_int
from afmgen.errors import InputError

# afmgen.sweep.plot.AXIS_CHOICES, repeated so that building the parser imports no sweep stage
AXIS_CHOICES = ("x", "y", "z", "max")

# a parent, so that the sweep file comes before --out among the required arguments (as in
# `afmgen sweep FILE.toml --out DIR` and its usage error)
FILE = parent("file", metavar="FILE.toml", help="sweep file: scenarios, parameters, run settings, metrics")


def add_arguments(sw) -> None:
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on the dask.distributed scheduler at ADDRESS, or local:N for a LocalCluster of N "
                         "workers (default: a process pool over every core, no cluster)")
    sw.add_argument("--resume", action="store_true", help="complete the sweep stored in OUT: run only the missing runs")
    sw.add_argument("--plot", action="store_true", help="also draw the standard views into OUT/figures")
    sw.add_argument("--axis", choices=AXIS_CHOICES,
                    help="with --plot: what per-axis metrics (settling time, peaks, ...) show: one axis, x, y or z "
                         "(figures named with it), or max, the largest of the three (default)")
    sw.add_argument("--workers", type=positive_int, help="local default only: worker processes (default: every core)")


def _print_summary(sweep, out, done):
    """Print what a finished sweep ran and stored; return its dataset."""
    from afmgen.sweep.engine import status_counts  # noqa: PLC0415
    from afmgen.sweep.store import CSV, STORE, load  # noqa: PLC0415

    ds = load(out)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(status_counts(ds).items()))
    print(f"sweep {sweep.name}: {sweep.size} runs ({done.written} now, {done.already} stored before) in "
          f"{done.wall_s:.1f} s: {counts}")
    for kind, message in sorted(done.messages.items()):
        print(f"  first {kind}: {message}")
    print(f"wrote {out / STORE} and {out / CSV}")
    return ds


def run(args) -> int:
    from afmgen.sweep.engine import run_sweep  # noqa: PLC0415
    from afmgen.sweep.spec import load_sweep  # noqa: PLC0415
    from afmgen.sweep.store import STORE, check_resumable, missing  # noqa: PLC0415

    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers: applies to the local default only (a cluster has its own workers)")
    if args.axis is not None and not args.plot:
        raise InputError("--axis: chooses what the figures show; add --plot, or draw them later with "
                         "`afmgen plot OUT --axis AXIS`")
    sweep = load_sweep(args.file)  # every point validated before anything is written
    out = out_folder(args.out)
    if (out / STORE).exists():
        check_resumable(sweep, out, args.resume)
    try:
        done = run_sweep(sweep, out, scheduler=args.scheduler, resume=args.resume, progress=sys.stderr.isatty(),
                         workers=args.workers)
    except KeyboardInterrupt:  # one line, the exit code of Ctrl-C
        if (out / STORE).exists():
            n = sweep.size - len(missing(sweep, out))
            print(f"afmgen: interrupted: {n} of {sweep.size} runs stored in {out / STORE}; "
                  f"complete it with --resume", file=sys.stderr)
        else:
            print("afmgen: interrupted before anything was stored", file=sys.stderr)
        # Ctrl-C promises the prompt back at once; the process ends now, and the final
        # garbage collection over every loaded library's objects (about a second on a
        # busy machine) would free nothing the end of the process does not
        gc.freeze()
        return INTERRUPTED
    ds = _print_summary(sweep, out, done)
    if args.plot:
        from afmgen.sweep.plot import figures  # noqa: PLC0415

        for path in figures(ds, out, axis=args.axis or "max"):
            print(f"wrote {path}")
    return 0


COMMAND = Command("sweep", "run a scenario's loop over a grid or a Monte Carlo sample of parameters (docs/sweep.md)", run,
                  add_arguments, parents=(FILE, OUT_REQUIRED), out="the folder for sweep.zarr (the dataset), sweep.csv and figures/")
