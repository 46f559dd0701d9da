"""``afmgen verify``: the design's assumptions (Appendices A, B) and the loops' spectra
checked (docs/verify.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from afmgen.cli.common import MODEL, OUT, Command, in_current_folder, out_folder, positive_int
from afmgen.errors import InputError

DEFAULT_OUT = Path("out") / "verify"
GRID_MIN = 9  # sample points per dimension of the domain search


def add_arguments(v) -> None:
    v.add_argument("--grid", type=positive_int,
                   help="sample points per dimension of the domain search (default: 241 for e, 97 for (e, z_f))")
    v.add_argument("--certify", action="store_true",
                   help="also prove the z-axis bounds by interval branch and bound (or find certified counterexamples)")
    v.add_argument("--strict", action="store_true",
                   help="exit 1 also when a sufficient-only condition fails (default: only necessary ones count)")
    v.add_argument("--expect", metavar="FILE",
                   help="TOML file, allowed_to_fail = [condition ids]: conditions that may fail without exit 1")
    v.add_argument("--quiet", action="store_true",
                   help="no progress, no table: only a line on stderr naming the conditions that fail (exit 1)")


def run(args) -> int:
    from afmgen.modelfile import load_model  # noqa: PLC0415
    from afmgen.verify.check import exit_code, read_expect, table, verify, write  # noqa: PLC0415

    out = out_folder(args.out, DEFAULT_OUT)  # before the computation (tens of seconds)
    model = load_model(args.model)
    if args.grid is not None and args.grid < GRID_MIN:
        raise InputError(f"--grid: must be an integer >= {GRID_MIN}, got {args.grid}")
    expect = read_expect(args.expect, model.scenarios) if args.expect is not None else None  # before the computation
    result = verify(model, grid=args.grid, progress=not args.quiet, certify=args.certify)
    path = write(result, out)
    if not args.quiet:
        print(table(result))
        print(f"report: {path}")
    code = exit_code(result, strict=args.strict, expect=expect)
    if code and args.quiet:  # the table says it otherwise
        print(f"afmgen: verify: {_failed(result, args.strict, expect)}; report: {path}", file=sys.stderr)
    return code


def _failed(result, strict: bool, expect) -> str:
    """The conditions that make verify exit 1, in words: the failing necessary ones (with
    --strict the sufficient-only ones too), less those the expect file allows."""
    from afmgen.verify import conditions as C  # noqa: PLC0415

    kinds = (C.NECESSARY, C.SUFFICIENT) if strict else (C.NECESSARY,)
    parts = []
    for kind in kinds:
        ids = [cid for cid in result.failing(kind) if cid not in (expect or ())]
        if ids:
            parts.append(f"{len(ids)} {kind} condition{'s' if len(ids) > 1 else ''} fail ({', '.join(ids)})")
    return "; ".join(parts)


COMMAND = Command("verify", "check the design's assumptions (Appendices A, B) and the loops' spectra", run, add_arguments,
                  parents=(MODEL, OUT),
                  out=f"folder for report.md, verify.json, figures (default: {in_current_folder(DEFAULT_OUT)})")
