"""``afmgen fmu``: an FMI 2.0 Co-Simulation FMU of a scenario's controller, plant or
closed loop (docs/fmu.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from afmgen.cli.common import MODEL, OUT, SCENARIO, Command, in_current_folder, make_folder, out_folder
from afmgen.errors import InputError

DEFAULT_OUT = Path("out") / "fmu"
# afmgen.fmu.KINDS, named here so that building the parser imports no design code
KINDS = ("controller", "plant", "closed-loop")


def add_arguments(fm) -> None:
    # checked in run (afmgen.fmu.check_kind), so that a missing or unknown kind is told the choices alike
    fm.add_argument("--kind", metavar="{" + ",".join(KINDS) + "}",
                    help="required: what the FMU holds, one of controller (the firmware library), plant ((2.2) with "
                         "the tip force (2.4)) or closed-loop (the loop that afmgen simulate runs)")
    fm.add_argument("--float32", action="store_true", help="controller: the float library <s>_ctrl_f32.c")
    fm.add_argument("--force", action="store_true",
                    help="export a design whose continuous or (controller) sampled loop is unstable, with a warning in its description")


def run(args) -> int:
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.fmu import check_kind, export, write  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    if args.kind is None:
        raise InputError(f"--kind: required, one of {', '.join(KINDS)}")
    check_kind(args.kind, args.float32)
    out = out_folder(args.out, DEFAULT_OUT)  # before the design and the build
    model = load_model(args.model)
    fmu = export(describe(model, args.scenario), args.kind, float32=args.float32, force=args.force)
    path = write(fmu, make_folder(out))
    print(f"wrote {path} (GUID {fmu.guid})")
    if fmu.warning:
        print(f"afmgen: {args.scenario}: {fmu.warning}", file=sys.stderr)
    return 0


COMMAND = Command("fmu", "write an FMI 2.0 Co-Simulation FMU of a scenario's controller, plant or closed loop", run,
                  add_arguments, parents=(SCENARIO, MODEL, OUT), out=f"output folder (default: {in_current_folder(DEFAULT_OUT)})")
