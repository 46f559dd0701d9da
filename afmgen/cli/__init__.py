"""Command line: ``afmgen simulate``, ``scan``, ``sweep``, ``generate``, ``fmu``, ``plot``,
``figures``, ``report``, ``verify`` and ``bench``, one module each; ``common`` holds what
they share. ``main`` is the only public name.

Exit codes: 0 success, 1 a check that failed (``verify``) or a report written without
some scenarios (``report``), 2 bad input or an unsafe design (one line each, no
traceback; nothing written, except that ``generate`` writes the safe scenarios), 3
numerical fault during simulation, 4 build failure, 5 a simulation that ran but is
flagged (the amplifier saturated beyond ``[amplifier] max_saturated_fraction``).
"""

from __future__ import annotations

import argparse

from afmgen import __version__
from afmgen.cli import bench, figures, fmu, generate, plot, report, scan, simulate, sweep, verify
from afmgen.cli.common import Parser, run_command

# the subcommands, in the order `afmgen --help` lists them
_COMMANDS = {c.name: c for c in (simulate.COMMAND, bench.COMMAND, report.COMMAND, figures.COMMAND, plot.COMMAND,
                                 verify.COMMAND, generate.COMMAND, scan.COMMAND, fmu.COMMAND, sweep.COMMAND)}


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="afmgen", description="AFM near-optimal control: generate C, simulate, verify.")
    p.add_argument("--version", action="version", version=f"afmgen {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=Parser)  # none given: main says so
    for c in _COMMANDS.values():
        s = sub.add_parser(c.name, help=c.help, parents=list(c.parents), epilog=f"OUT: {c.out}" if c.out else None)
        if c.add_arguments is not None:
            c.add_arguments(s)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:  # `afmgen` alone: the usage line, then what is missing (exit 2, as argparse)
        usage = " ".join(parser.format_usage().split())
        parser.exit(2, f"{usage}\nafmgen: error: a command is required (afmgen --help says what each does)\n")
    return run_command(_COMMANDS[args.command].run, args)
