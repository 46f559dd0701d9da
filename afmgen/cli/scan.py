"""``afmgen scan``: one raster frame over a sample, its image in Gwyddion files
(docs/imaging.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from afmgen.cli.common import MODEL, OUT, SCENARIO, Command, in_current_folder, make_folder, out_folder, positive, seconds, typed

DEFAULT_OUT = Path("out") / "scan"


# --size X[,Y] [m] and --pixels N[,M]
_pair_m = typed(float, lambda v: 0 < v < float("inf"), "X[,Y], finite numbers > 0 in m", pair=True)
_pair_px = typed(int, lambda v: v >= 2, "N[,M], integers >= 2", pair=True)


def add_arguments(sc) -> None:
    sc.add_argument("--sample", required=True, metavar="SPEC",
                    help="a built-in (flat, step, lattice, defects, particle, rough, domains; e.g. step:height=3.35e-10), "
                         "a sample file .toml, a Gwyddion .gwy/.gsf, or a .npy height map [m]")
    sc.add_argument("--sample-size", type=_pair_m, metavar="X,Y", help="extent of a .npy height map [m]")
    sc.add_argument("--size", type=_pair_m, required=True, metavar="X[,Y]", help="frame size [m] (Y defaults to X)")
    sc.add_argument("--pixels", type=_pair_px, required=True, metavar="N[,M]", help="pixels per line, lines (M defaults to N)")
    sc.add_argument("--line-rate", type=positive("Hz"), required=True, metavar="HZ",
                    help="lines (trace + retrace) per second [Hz]")
    sc.add_argument("--mode", choices=["gap", "force"], default="gap",
                    help="gap: z follows the surface (an ideal gap sensor); force: a PI loop holds the force ([scan])")
    sc.add_argument("--dt", type=seconds, help="largest integrator step [s] (default: the scenario's)")
    sc.add_argument("--force", action="store_true", help="run even if --dt is beyond the method's stability bound")


def run(args) -> int:
    from afmgen.imaging import parse_spec, scan  # noqa: PLC0415
    from afmgen.imaging.export import summary, write  # noqa: PLC0415
    from afmgen.imaging.scan import plan  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    out = out_folder(args.out, DEFAULT_OUT)  # before any work
    model = load_model(args.model)
    model.scenario(args.scenario)
    sample = parse_spec(args.sample, args.sample_size)
    plan(model, args.scenario, sample, args.size, args.pixels, args.line_rate, args.mode, args.dt)  # checks, cheap
    frame = scan(model, args.scenario, sample, args.size, args.pixels, args.line_rate, args.mode, dt=args.dt,
                 progress=sys.stderr.isatty(), force=args.force)
    write(frame, make_folder(out))
    print(summary(frame))
    print(f"wrote {out}/scan.gwy, scan_*.gsf, scan.npz, scan.png")
    return 0


COMMAND = Command("scan", "scan a sample: one raster frame, its image in Gwyddion files (docs/imaging.md)", run,
                  add_arguments, parents=(SCENARIO, MODEL, OUT), out=f"output folder (default: {in_current_folder(DEFAULT_OUT)})")
