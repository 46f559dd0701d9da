"""What the commands share: the parser class, the ``Command`` record each command module
fills in, the parent parsers of ``scenario``, ``--model`` and ``--out`` (built once, given
to every command that takes them), argument types, the checks of output paths, and the
mapping of errors to exit codes.

Building the parser reads only the default model file's scenario names: no design, and
none of CasADi, scipy, sympy or mpmath is imported.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from afmgen.errors import AfmgenError, InputError
from afmgen.paths import DEFAULT_MODEL, REPO_ROOT
from afmgen.modelfile.schema import load_model

INTERRUPTED = 130  # exit code of Ctrl-C, as a shell reports it


# A value that starts with a minus sign but is a number, or a comma-separated list of
# numbers (--window -1e-3,2e-3): -1, -1.5, -.5, -1e-3, -2E+6, -inf, -nan. argparse alone
# takes only -1 and -1.5 for values and reads -1e-3 as an unknown option.
_NUMBER = r"(?:(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|inf(?:inity)?|nan)"
NEGATIVE_NUMBER = re.compile(rf"-{_NUMBER}(?:,[-+]?{_NUMBER})*", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """The parser of ``afmgen`` and of each command: its errors are one line with exit
    code 2, and a negative number in any notation is a value (``--t-end -1e-3`` reaches
    the option's own range check) since no option of afmgen looks like a number."""

    def error(self, message):  # one line, exit code 2
        self.exit(2, f"afmgen: error: {message}\n")

    def _parse_optional(self, arg_string):
        if NEGATIVE_NUMBER.fullmatch(arg_string) and arg_string not in self._option_string_actions:
            return None  # a positional string: the value of the option before it
        return super()._parse_optional(arg_string)


@dataclass(frozen=True)
class Command:
    """One subcommand: its name and one-line ``help``, the shared ``parents`` it takes,
    ``add_arguments(parser)`` for its own options, ``run(args) -> exit code``, and
    ``out``, what its ``--out`` is and defaults to (shown below its options)."""

    name: str
    help: str
    run: Callable[[argparse.Namespace], int]
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    parents: tuple[argparse.ArgumentParser, ...] = ()
    out: str | None = None


def run_command(run: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``run(args)``, with an afmgen error turned into its one line on stderr and its exit
    code (2 bad input, 3 numerical fault, 4 build failure), and Ctrl-C into 130."""
    try:
        return run(args)
    except AfmgenError as exc:
        print(f"afmgen: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("afmgen: interrupted", file=sys.stderr)
        return INTERRUPTED


# --- argument types ---------------------------------------------------------------------

def typed(convert, ok, constraint: str, unreadable: str | None = None, pair: bool = False):
    """An argparse type: ``convert`` the text (with ``pair``, one or two comma-separated
    values, returned as (first, last)) and check each value with ``ok``; otherwise
    "must be <constraint>, got '<text>'" (``unreadable``: the wording for a text that does
    not convert, when it differs)."""
    def parse(text):
        try:
            vals = [convert(v) for v in text.split(",")] if pair else [convert(text)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {unreadable or constraint}, got {text!r}") from None
        if len(vals) not in (1, 2) or not all(ok(v) for v in vals):
            raise argparse.ArgumentTypeError(f"must be {constraint}, got {text!r}")
        return (vals[0], vals[-1]) if pair else vals[0]

    return parse


def positive(unit: str):
    """An argparse type: a finite number > 0 in ``unit``."""
    return typed(float, lambda v: 0 < v < float("inf"), f"a finite number > 0 ({unit})", f"a number > 0 ({unit})")


def integer(minimum: int):
    """An argparse type: an integer >= ``minimum``."""
    return typed(int, lambda v: v >= minimum, f"an integer >= {minimum}")


seconds = positive("s")
positive_int, count = integer(1), integer(0)


# --- the shared parent parsers ----------------------------------------------------------

def _default_scenarios() -> str:
    """The default model file's scenario names, for help text; empty when that file
    cannot be read (its error is the run's to report, not the parser's)."""
    try:
        return ", ".join(load_model().scenarios)
    except AfmgenError:
        return ""


def parent(*names: str, **options) -> argparse.ArgumentParser:
    """A parent parser (argparse's ``parents=[...]``) holding the one argument ``names``."""
    holder = argparse.ArgumentParser(add_help=False)
    holder.add_argument(*names, **options)
    return holder


_names = _default_scenarios()
SCENARIO = parent("scenario", help="scenario name from the model file" + (f" (default model: {_names})" if _names else ""))
MODEL = parent("--model", help=f"model file (default: {DEFAULT_MODEL.relative_to(REPO_ROOT).as_posix()})")
# Each command says what its --out is below its options (Command.out): one option, many meanings.
OUT = parent("--out", help="where to write (see OUT below)")
OUT_REQUIRED = parent("--out", required=True, help="where to write (see OUT below)")


# --- output paths, checked before any work ----------------------------------------------

def in_current_folder(default: Path) -> str:
    """How help text names a default output folder relative to the current folder."""
    return f"./{default.as_posix()}, in the current folder"


def check_writable(folder: Path, flag: str) -> None:
    """InputError unless a file can be created in the existing ``folder``. os.access
    says yes to root everywhere but on a read-only mount, so a folder without any write
    permission bit (chmod a-w) counts as read-only for root too, and a temporary file is
    created and removed to catch what neither shows (/proc, some network mounts)."""
    shown = str(folder)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: folder {shown!r} is not writable")
    mode = folder.stat().st_mode
    if not mode & 0o222:
        raise InputError(f"{flag}: folder {shown!r} is not writable (read-only, mode {mode & 0o777:o})")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".afmgen-write-test-")
    except OSError as exc:
        raise InputError(f"{flag}: folder {shown!r} is not writable ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def check_file_out(path, flag: str = "--out") -> None:
    """InputError when the folder of the output file ``path`` is a file."""
    parent = Path(path).parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{flag}: cannot write {str(path)!r}: {str(parent)!r} is a file, not a folder")


def out_folder(path, default: Path | None = None, flag: str = "--out") -> Path:
    """The output folder ``path`` (or ``default`` when it is None), checked before any
    work: a folder, or one that can be created, and writable. A given folder that does
    not exist yet needs its parent to exist; a default folder may need its parents made
    too (``out/`` of ``out/verify``). InputError, one line, otherwise."""
    out = Path(path) if path is not None else default
    shown = f"the default folder {str(out)!r}" if path is None else repr(str(out))
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise InputError(f"{flag}: {shown} is a file, not a folder")
        check_writable(out, flag)
        return out
    parent = out.parent
    if path is None:  # the nearest existing folder above a default folder
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{flag}: cannot create {shown}: {str(parent)!r} is a file, not a folder")
    if not parent.is_dir():
        raise InputError(f"{flag}: folder {str(parent)!r} does not exist")
    check_writable(parent, flag)
    return out


def make_folder(out: Path, flag: str = "--out") -> Path:
    """Create the checked output folder ``out`` (and its parents); InputError, one line,
    when the system refuses."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{flag}: cannot create folder {str(out)!r} ({exc.strerror})") from None
    return out
