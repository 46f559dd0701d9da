"""``afmgen bench``: the generated loop against the alternatives (afmgen.tools.bench)."""

from __future__ import annotations

from afmgen.cli.common import OUT, Command, make_folder, out_folder


def add_arguments(b) -> None:
    b.add_argument("--quick", action="store_true", help="shorter runs, one repeat")


def run(args) -> int:
    from afmgen.tools.bench import BENCH_DIR, main as bench_main  # noqa: PLC0415

    out = out_folder(args.out, BENCH_DIR)
    bench_main(quick=args.quick, out_dir=make_folder(out))
    return 0


COMMAND = Command("bench", "benchmark the generated loop against the alternatives", run, add_arguments, parents=(OUT,),
                  out="folder for results.md and results.json (default: the repository's bench/)")
