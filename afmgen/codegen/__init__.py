"""Stage 4, code generation: a scenario's description -> the files of
``generated/<scenario>/`` (C kernels printed by CasADi; the C loop, API header, main,
Makefile and ctypes wrapper of the simulation target; the firmware controller library;
``design.json``, the description they were rendered from; ``manifest.json``).

``generate`` is pure (no disk access) and deterministic, so ``make generate``
reproduces ``generated/`` byte for byte; ``write_tree`` writes one scenario's files
atomically.

A design whose continuous loop or firmware sampled loop is unstable
(``afmgen.design.safety``) is refused with InputError before anything is rendered;
``force=True`` renders it anyway, with the reason as a WARNING line in every banner.
"""

from __future__ import annotations

import json

from afmgen.codegen import ctrl, sim
from afmgen.codegen.render import c_name, with_warning
from afmgen.codegen.tree import code_hash, manifest, write_tree
from afmgen.design import safety
from afmgen.design.description import Description, describe
from afmgen.modelfile.types import ModelFile

__all__ = ["c_name", "code_hash", "generate", "manifest", "render", "render_simulation", "write_tree"]


def render_simulation(desc: Description, warning: str = "") -> dict[str, str]:
    """The simulation target's files alone (kernels, loop, ensemble, main, wrapper,
    Makefile), as a simulation build compiles them: no firmware, which is then not
    computed. ``warning`` as for :func:`render`."""
    files = sim.sources(desc)
    if warning:
        j = desc.loop_json()
        files = {n: with_warning(t, j, warning) for n, t in files.items()}
    return files


def render(desc: Description, warning: str = "") -> dict[str, str]:
    """All files of one scenario's tree as ``{file name: text}``; ``warning`` (if any) is
    added to every banner."""
    files = sim.sources(desc)
    files.update(ctrl.sources(desc))
    if warning:
        j = desc.loop_json()
        files = {n: with_warning(t, j, warning) for n, t in files.items()}
    files["design.json"] = json.dumps(desc.json(), indent=1, sort_keys=True) + "\n"
    files["manifest.json"] = json.dumps(manifest(files), indent=1, sort_keys=True) + "\n"
    return files


def generate(model: ModelFile, scenario: str, force: bool = False) -> dict[str, str]:
    """All files of ``generated/<scenario>/`` as ``{file name: text}`` (deterministic).

    An unsafe design (``afmgen.design.safety.check``) raises InputError unless ``force``,
    which renders it with the warning in its banners."""
    desc = describe(model, scenario)
    return render(desc, safety.refuse(safety.check(desc), "generate", force))
