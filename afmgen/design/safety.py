"""Is a scenario's design safe to generate and build? Two facts the design already has:

  * the continuous closed loop is stable: the spectral abscissa of its linearisation
    ``desc.loop.J`` (largest real part of the eigenvalues, 40 digits per axis,
    :func:`afmgen.design.stability.eigenvalues`) is < 0 [1/s];
  * the firmware library's sampled loop is stable at its sample period Ts: the spectral
    radius of the linearised sampled loop (:func:`afmgen.design.firmware.spectral_radius`,
    double coefficients) is < 1.

If either fails, the verdict's message names the scenario, the failing number, the
growing mode and its cause with the key to turn (:mod:`afmgen.design.diagnosis`; for the
sampled continuous law also the largest stable Ts,
:func:`afmgen.design.firmware.largest_stable_Ts`, searched only then).

Each number is asked of ``store(parts, compute)``, a cache of values derived from the
description (``afmgen.run.build.checked`` passes the derived-results cache, under the same
keys as ``afmgen.run.request.stable_step``); without it they are computed here. The keys
are the loop's hash (``loop_sha256``: the firmware is made from the same numbers), so a
check without the firmware neither computes it nor needs more of the description than
its Jacobian ``loop.J``, which a run-time record (``afmgen.run.record``) has too. Either
way a verdict is kept per process, so a check costs nothing the second time. The
extended-precision modules are imported only to compute a number.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from afmgen.cache import memo
from afmgen.errors import InputError
from afmgen.files import source_fingerprint
from afmgen.paths import PACKAGE_DIR

# largest_stable_Ts searches from here (the cascade's bound, 2.7e-13 s, is below the
# function's default of 1e-11 s); docs/firmware.md uses the same range.
TS_MIN = 1e-14
TS_MAX = 1e-5

Store = Callable[[list[str], Callable[[], Any]], Any]


@dataclass(frozen=True)
class Verdict:
    """Stability of one scenario's design: ``abscissa`` [1/s] of the continuous loop,
    ``radius`` of the sampled loop at ``Ts`` [s], ``largest_stable_Ts`` [s] (searched only
    for an unstable sampled loop of the continuous law, else None; 0 if no Ts from TS_MIN
    up is stable) and, if unsafe, a one-line ``reason`` (:mod:`afmgen.design.diagnosis`)."""

    scenario: str
    Ts: float
    abscissa: float
    radius: float | None
    largest_stable_Ts: float | None = None
    reason: str = ""

    @property
    def safe(self) -> bool:
        return not self.reason

    @property
    def message(self) -> str:
        """``<scenario>: <reason>`` (empty if safe)."""
        return f"{self.scenario}: {self.reason}" if self.reason else ""

    @property
    def warning(self) -> str:
        """The banner line of a tree generated anyway (``--force``); empty if safe."""
        return f"WARNING: generated with --force: {self.reason}" if self.reason else ""


_FINGERPRINT = memo("afmgen.design.safety.fingerprint")  # "sha256" -> stability_fingerprint(), read once per process


def stability_fingerprint() -> str:
    """Fingerprint of the code that computes the stability numbers (part of their cache
    keys, so that editing it invalidates them)."""
    if "sha256" not in _FINGERPRINT:
        files = (PACKAGE_DIR / "design" / "stability.py", PACKAGE_DIR / "design" / "firmware.py")
        _FINGERPRINT["sha256"] = source_fingerprint(*files)
    return _FINGERPRINT["sha256"]


def _direct(parts: list[str], compute: Callable[[], Any]) -> Any:
    return compute()


_VERDICTS = memo("afmgen.design.safety.verdicts")  # (loop sha256, Ts, firmware) -> Verdict


def abscissa(desc) -> float:
    """Largest real part of the eigenvalues of the continuous loop's Jacobian [1/s]."""
    from afmgen.design.stability import abscissa as of_matrix  # noqa: PLC0415  (mpmath, only on a cache miss)

    return of_matrix(desc.loop.J)


def _radius(desc, Ts: float) -> float:
    from afmgen.design.firmware import spectral_radius  # noqa: PLC0415  (the firmware's design, only on a cache miss)

    return spectral_radius(desc, Ts)


def _largest_Ts(desc) -> float:
    from afmgen.design.firmware import largest_stable_Ts  # noqa: PLC0415  (only for an unsafe design)

    return largest_stable_Ts(desc, Ts_min=TS_MIN, Ts_max=TS_MAX)


def _bound_text(h: float) -> str:
    if h <= 0:
        return f"no Ts from {TS_MIN:g} s up is stable"
    if h >= TS_MAX:
        return f"every Ts from {TS_MIN:g} s up to {TS_MAX:g} s is stable"
    return f"the largest stable Ts is {h:.3g} s"


def check(desc, store: Store | None = None, firmware: bool = True) -> Verdict:
    """The verdict on ``desc`` (an :class:`afmgen.design.description.Description`): the
    continuous loop and, with ``firmware``, the sampled loop of the firmware library at
    its Ts (without it, ``radius`` is None)."""
    Ts = float(desc.scenario.Ts)
    key = desc.loop_sha256
    memo = (key, Ts, firmware)
    if memo in _VERDICTS:
        return _VERDICTS[memo]
    store = store or _direct
    name = desc.scenario.name
    code = stability_fingerprint()
    a = float(store([key, code, "abscissa"], lambda: abscissa(desc)))
    r = float(store([key, code, "sampled_radius", repr(Ts)], lambda: _radius(desc, Ts))) if firmware else None
    reason, h = "", None
    if not a < 0:  # the continuous loop: Ts has nothing to do with it
        from afmgen.design.diagnosis import continuous_reason  # noqa: PLC0415  (only for an unsafe design)

        reason = continuous_reason(desc, a)  # a run-time record has all it reads
    elif firmware and not r < 1:
        from afmgen.design.diagnosis import sampled_reason  # noqa: PLC0415

        def bound() -> str:
            nonlocal h
            h = float(store([key, code, "largest_stable_Ts", repr(TS_MIN), repr(TS_MAX)], lambda: _largest_Ts(desc)))
            return _bound_text(h)

        reason = sampled_reason(desc, Ts, r, bound)
    verdict = Verdict(name, Ts, a, r, h, reason)
    _VERDICTS[memo] = verdict
    return verdict


def refusal(verdict: Verdict, what: str) -> str:
    """The one line that refuses an unsafe ``verdict``; ``what``: the refused action
    ("generate", "build", "export")."""
    return f"{what}: {verdict.message}; use --force to {what} it anyway"


def refuse(verdict: Verdict, what: str, force: bool) -> str:
    """The banner warning of ``verdict`` ("" if safe); InputError (:func:`refusal`) if it
    is unsafe and not ``force``."""
    if verdict.safe:
        return ""
    if not force:
        raise InputError(refusal(verdict, what))
    return verdict.warning
