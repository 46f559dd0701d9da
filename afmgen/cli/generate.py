"""``afmgen generate``: the generated tree of every scenario (or of those named)."""

from __future__ import annotations

import sys
from pathlib import Path

from afmgen.cli.common import MODEL, OUT, Command, in_current_folder, out_folder

# relative to the current folder: `make generate` runs from the repository's top, so it
# rewrites the committed generated/
DEFAULT_OUT = Path("generated")


def add_arguments(g) -> None:
    g.add_argument("--force", action="store_true",
                   help="write a design whose continuous or sampled (firmware Ts) loop is unstable, with a warning in its banners")
    g.add_argument("scenarios", nargs="*", help="scenarios (default: all in the model file)")


def run(args) -> int:
    from afmgen.codegen import generate, write_tree  # noqa: PLC0415
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.design.safety import refusal, refuse  # noqa: PLC0415
    from afmgen.run.build import checked  # noqa: PLC0415
    from afmgen.errors import InputError  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    out = out_folder(args.out, DEFAULT_OUT)
    model = load_model(args.model)
    names = args.scenarios or list(model.scenarios)
    for n in names:
        model.scenario(n)  # InputError naming the known scenarios
    # Stability of every scenario first (numbers from the derived-results cache): every
    # refused scenario is named, the others are generated, before anything is written.
    warnings, refused = {}, []
    for n in names:
        verdict = checked(describe(model, n))
        if verdict.safe or args.force:
            warnings[n] = refuse(verdict, "generate", args.force)
        else:
            refused.append(refusal(verdict, "generate"))
    trees = {n: generate(model, n, force=args.force) for n in warnings}
    for n, files in trees.items():
        write_tree(files, out / n)
        print(f"generated {out.name}/{n}/ ({len(files)} files)")
        if warnings[n]:
            print(f"afmgen: {n}: {warnings[n]}", file=sys.stderr)
    if len(refused) == 1 and not trees:
        raise InputError(refused[0])
    for line in refused:
        print(f"afmgen: {line}", file=sys.stderr)
    return 2 if refused else 0


COMMAND = Command("generate", "write ./generated/<scenario>/ for every scenario", run, add_arguments, parents=(MODEL, OUT),
                  out=f"output folder (default: {in_current_folder(DEFAULT_OUT)})")
