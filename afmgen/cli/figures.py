"""``afmgen figures``: the per-scenario figure groups of raster runs, PNG."""

from __future__ import annotations

from pathlib import Path

from afmgen.cli.common import MODEL, OUT, Command, in_current_folder, make_folder, out_folder
from afmgen.errors import InputError

DEFAULT_OUT = Path("out") / "figures"


def add_arguments(f) -> None:
    f.add_argument("--scenario", action="append", dest="scenarios", metavar="S",
                   help="draw only scenario S (repeatable; default: every scenario of the model file)")


def run(args) -> int:
    from afmgen.report.figures import scenario_groups  # noqa: PLC0415
    from afmgen.run.runtime import simulate  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    out = out_folder(args.out, DEFAULT_OUT)
    model = load_model(args.model)
    names = list(dict.fromkeys(args.scenarios or model.scenarios))
    for n in names:
        if n not in model.scenarios:
            raise InputError(f"--scenario: must be one of {', '.join(model.scenarios)}, got {n!r}")
    make_folder(out)
    for sc in names:
        files = scenario_groups(model, simulate(model, sc, reference="raster"), out)
        print(f"{sc}: {len(files)} figures in {out}/")
    return 0


COMMAND = Command("figures", "the per-scenario figure groups (raster reference), PNG", run, add_arguments,
                  parents=(MODEL, OUT), out=f"output folder (default: {in_current_folder(DEFAULT_OUT)})")
