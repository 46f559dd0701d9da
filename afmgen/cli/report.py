"""``afmgen report``: figures, sweeps and the thesis' claims checked, as DIR/report.md.

Exit codes: 0 every scenario ran; 1 the report was written without the scenarios it could
not run (each named on stderr with its reason, and in the report's "Scenarios left out");
2 bad input, or no scenario of the model can run (nothing written); 3 every scenario's run
faulted (nothing written).
"""

from __future__ import annotations

from pathlib import Path

from afmgen.cli.common import MODEL, OUT, Command, in_current_folder, out_folder

DEFAULT_OUT = Path("out")


def add_arguments(r) -> None:
    r.add_argument("--quick", action="store_true", help="shorter horizons and coarser sweeps")


def run(args) -> int:
    from afmgen.report.document import build  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    out = out_folder(args.out, DEFAULT_OUT)
    model = load_model(args.model)
    build(model, out, quick=args.quick)
    return 0


COMMAND = Command("report", "figures, sweeps and the thesis' claims checked, as DIR/report.md (exit 1: some "
                  "scenario left out, named on stderr)", run, add_arguments,
                  parents=(MODEL, OUT), out=f"output folder (default: {in_current_folder(DEFAULT_OUT)})")
