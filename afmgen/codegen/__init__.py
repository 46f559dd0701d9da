"""Stage 4, code generation: a scenario's description -> the files of
``generated/<scenario>/`` (C kernels printed by CasADi; the C loop, API header, main,
Makefile and ctypes wrapper of the simulation target; the firmware controller library;
``design.json``, the description they were rendered from; ``manifest.json``).

``generate`` is pure (no disk access) and deterministic, so ``make generate``
reproduces ``generated/`` byte for byte; ``write_tree`` writes one scenario's files
atomically.
"""

from __future__ import annotations

import json

from afmgen.codegen import ctrl, sim
from afmgen.codegen.render import c_name
from afmgen.codegen.tree import code_hash, manifest, write_tree
from afmgen.design.description import Description, describe
from afmgen.spec.types import ModelFile

__all__ = ["c_name", "code_hash", "generate", "manifest", "render", "write_tree"]


def render(desc: Description) -> dict[str, str]:
    """All files of one scenario's tree as ``{file name: text}``."""
    files = sim.sources(desc)
    files.update(ctrl.sources(desc))
    files["design.json"] = json.dumps(desc.json(), indent=1, sort_keys=True) + "\n"
    files["manifest.json"] = json.dumps(manifest(files), indent=1, sort_keys=True) + "\n"
    return files


def generate(model: ModelFile, scenario: str) -> dict[str, str]:
    """All files of ``generated/<scenario>/`` as ``{file name: text}`` (deterministic)."""
    return render(describe(model, scenario))
