"""Error types shared by every stage; the CLI maps each to an exit code."""

from __future__ import annotations


class AfmgenError(Exception):
    """Base class: a one-line message meant for the user, and the CLI exit code."""

    exit_code = 1


class InputError(AfmgenError):
    """Bad model file, bad CLI argument or bad API argument (exit code 2)."""

    exit_code = 2


class BuildError(AfmgenError):
    """The C compiler is missing or rejected the generated code (exit code 4)."""

    exit_code = 4


class CodegenError(AfmgenError):
    """The code generator met generated text it cannot transform (exit code 4, like a
    build failure: no code is written)."""

    exit_code = 4


class SimulationFault(AfmgenError):
    """The C loop stopped on a numerical fault (exit code 3).

    ``result`` holds what was recorded up to the fault (flagged as truncated).
    """

    exit_code = 3

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result
