"""What a run reads of a scenario's description, kept on disk so that a later process
runs from the caches without designing anything.

A continuous run (``afmgen.run.runtime.simulate``) needs of the description only its
shapes (n_w, n_o, n_a, n_s, the observer), the initial state x0 [SI], z_b [m], per axis
k_t [N/m], m_t [kg], k_p [N/m] and T [N/V], the loop's Jacobians J and L (the exponential
method's tables and the stability bounds are functions of them) and the loop's hash
``loop_sha256`` (the key of its build and of its derived results). A
:class:`RunRecord` holds exactly that, and is stored as JSON in the derived-results
cache (``<cache>/derived/<key>.json``, ``afmgen.run.derived``). Its key hashes everything
that determines it:

* the model file's content hash and its parsed parameters, its name (part of the
  description) and the scenario (and the imaging mode, if any);
* afmgen's version and the sha256 of afmgen's own source files that make a description
  (DESIGN_SOURCES: the model file's parser, the physics, the design);
* the versions of the packages the design computes with (DEPENDENCIES).

So a changed model file, design code or package is a new key, and a stale record is
never read. On a miss the description is built (``describe``: CasADi, scipy, mpmath) and
the record stored; a hit costs one file read, with none of those packages imported.
Python's JSON writes every double with the digits that round-trip, so a record's numbers
are the description's bit for bit. The firmware is not part of a record: it is computed
only where it runs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from afmgen import __version__
from afmgen.cache import installed_version, memo
from afmgen.files import source_fingerprint
from afmgen.paths import PACKAGE_DIR
from afmgen.run.derived import cached
from afmgen.modelfile.types import ModelFile, Scenario

if TYPE_CHECKING:
    from afmgen.design.description import Description

RECORD_VERSION = "run-record-v1"  # the layout of a stored record
# afmgen's modules whose code decides a description (globs under the package folder)
DESIGN_SOURCES = ("__init__.py", "errors.py", "paths.py", "exact.py", "abi.py", "modelfile/*.py", "physics/*.py", "design/*.py",
                  "run/record.py")
DEPENDENCIES = ("casadi", "numpy", "scipy", "mpmath", "sympy")


@dataclass(frozen=True)
class RunAxis:
    """One axis' constants a run reads: k_t [N/m], m_t [kg], k_p [N/m], T [N/V]."""

    k_t: float
    m_t: float
    k_p: float
    T: float


@dataclass(frozen=True)
class RunLoop:
    """The loop's shapes and linear forms (as ``afmgen.design.loop.Loop`` has them): n_w
    states, n_o of the observer, n_a of the amplifier, n_s of the force loop; J, the
    Jacobian at the equilibrium, and L, its implicit part (n_w x n_w, SI)."""

    n_w: int
    n_o: int
    n_a: int
    n_s: int
    observer: str | None
    scan: str | None
    J: np.ndarray
    L: np.ndarray


@dataclass(frozen=True, eq=False)
class RunRecord:
    """What a run reads of a scenario's description (module doc), with the attribute names
    of :class:`afmgen.design.description.Description`, so the run stage takes either."""

    model: ModelFile
    scenario: Scenario
    loop: RunLoop
    axes: tuple[RunAxis, RunAxis, RunAxis]
    x0: np.ndarray
    z_b: float
    loop_sha256: str

    @property
    def name(self) -> str:
        return self.scenario.name

    def description(self) -> Description:
        """The full description (designed, or from the process' memo): for a build."""
        from afmgen.design.description import describe  # noqa: PLC0415  (CasADi, scipy, mpmath: only on a miss)

        return describe(self.model, self.scenario.name, scan=self.loop.scan)


_FINGERPRINT = memo("afmgen.run.record.fingerprint")  # "sha256" -> design_fingerprint(), read once per process


def design_fingerprint() -> str:
    """sha256 of afmgen's version, its DESIGN_SOURCES and the DEPENDENCIES' versions."""
    if "sha256" not in _FINGERPRINT:
        files = [f for pattern in DESIGN_SOURCES for f in sorted(PACKAGE_DIR.glob(pattern))]
        versions = " ".join(f"{n}={installed_version(n)}" for n in DEPENDENCIES)
        text = f"{__version__}\0{source_fingerprint(*files)}\0{versions}"
        _FINGERPRINT["sha256"] = hashlib.sha256(text.encode()).hexdigest()
    return _FINGERPRINT["sha256"]


def key_parts(model: ModelFile, scenario: str, scan: str | None = None) -> list[str]:
    """The parts of a record's cache key (module doc)."""
    params = json.dumps(model.parameters(), sort_keys=True, default=repr)
    return [RECORD_VERSION, model.sha256, hashlib.sha256(params.encode()).hexdigest(), model.name, scenario,
            scan or "", design_fingerprint()]


def to_json(desc: Description) -> dict:
    """The record of a description as JSON data."""
    lp = desc.loop
    return {
        "scenario": desc.scenario.name, "n_w": lp.n_w, "n_o": lp.n_o, "n_a": lp.n_a, "n_s": lp.n_s,
        "observer": lp.observer, "scan": lp.scan, "J": lp.J.tolist(), "L": lp.L.tolist(), "x0": desc.x0.tolist(),
        "z_b": desc.z_b, "axes": [[float(ax.k_t), float(ax.m_t), float(ax.k_p), float(ax.T)] for ax in desc.axes],
        "loop_sha256": desc.loop_sha256,
    }


def from_json(model: ModelFile, j: dict) -> RunRecord:
    loop = RunLoop(j["n_w"], j["n_o"], j["n_a"], j["n_s"], j["observer"], j["scan"],
                   np.array(j["J"], dtype=float), np.array(j["L"], dtype=float))
    x0 = np.array(j["x0"], dtype=float)
    axes = tuple(RunAxis(*map(float, a)) for a in j["axes"])
    return RunRecord(model, model.scenario(j["scenario"]), loop, axes, x0, float(j["z_b"]), j["loop_sha256"])


_MEMO = memo("afmgen.run.record.records")  # tuple(key_parts) -> RunRecord


def record(model: ModelFile, scenario: str, scan: str | None = None) -> RunRecord:
    """The :class:`RunRecord` of ``scenario`` (``scan``: of its imaging loop), from the
    disk cache, else from its description (stored then). InputError, as ``describe``, for
    an unknown scenario or scan mode."""
    model.scenario(scenario)  # InputError naming the known scenarios
    parts = key_parts(model, scenario, scan)
    held = tuple(parts)
    if held not in _MEMO:
        def compute() -> dict:
            from afmgen.design.description import describe  # noqa: PLC0415  (only on a miss)

            return to_json(describe(model, scenario, scan=scan))

        _MEMO[held] = from_json(model, cached(parts, compute))
    return _MEMO[held]
