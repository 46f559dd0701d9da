"""Sweep stage, the worker side: run a batch of runs of one build variant, return metrics.

:func:`run_batch` is the one function every executor runs (the local process pool, a
Dask ``LocalCluster``, a remote cluster). A batch is plain data: the base model file
(typed and frozen, it pickles), the scenario, the changes that need their own build
and, per run, its flat index and its initial-state changes. The worker makes the
variant, describes it and loads its compiled library itself (a ctypes handle cannot be
pickled), building it into its own cache when the cache lacks it; the variant's label
depends only on the changes, so every worker builds the same library. A faulted or
refused run is a result (its status), never an exception out of the batch.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass

import numpy as np

from afmgen.cache import memo
from afmgen.errors import BuildError, InputError, SimulationFault
from afmgen.physics.model import initial_state
from afmgen.run.metrics import composite_cost, settling_time
from afmgen.run.record import record
from afmgen.run.runtime import simulate
from afmgen.modelfile.facts import SimStatus
from afmgen.modelfile.schema import with_changes
from afmgen.modelfile.types import ModelFile

# Status of a run in the dataset (CF flag_values / flag_meanings): the C loop's codes,
# and the sweep's own for a run that never started.
NOT_RUN = -1
REFUSED = 20  # the design is unstable or the step is beyond the method's stability bound (InputError)
BUILD_FAILED = 21
STATUS_NAMES = {NOT_RUN: "not-run", **{int(s): s.short.replace(" ", "-") for s in SimStatus}, REFUSED: "refused",
                BUILD_FAILED: "build-failed"}
_CODE_OF_TEXT = {s.text: int(s) for s in SimStatus}
CONVERGED_FRACTION, CONVERGED_FLOOR = 0.02, 1e-9  # converged: |e_1(end)| <= 2 % of |e_1(0)|, at least of 1 nm


@dataclass(frozen=True)
class Batch:
    """Runs of one scenario on one build variant: ``runs`` holds (flat index, initial
    changes as a tuple of (path, value)) pairs."""

    model: ModelFile
    scenario: str
    build: tuple  # ((path, value), ...): the changes that need their own build
    label: str
    runs: tuple
    reference: str
    t_end: float
    dt: float | None
    integrator: str | None
    record_every: int
    metrics: tuple[str, ...]
    quick_build: bool = False  # compile the variant unoptimised: its runs are short (afmgen.run.build)


_VARIANTS = memo("afmgen.sweep.worker.variants")  # (model sha256, changes) -> the variant


def _variant(model: ModelFile, build: tuple, label: str) -> ModelFile:
    key = (model.sha256, build)
    if key not in _VARIANTS:
        _VARIANTS[key] = with_changes(model, dict(build), label) if build else model
    return _VARIANTS[key]


def initial_vector(variant: ModelFile, scenario: str, initial: tuple) -> np.ndarray | None:
    """x0 of a run whose initial state changes by ``initial`` (None: the variant's own):
    the plant part from the variant with those changes (Table 3.2's coordinates through
    ``initial_state``), the observer and amplifier states at 0 as ``describe`` has them
    (read from the run-time record, afmgen.run.record)."""
    if not initial:
        return None
    full = with_changes(variant, dict(initial), "initial state")
    x0 = record(variant, scenario).x0.copy()
    x0[0:12] = initial_state(full)
    return x0


def metrics_of(model: ModelFile, res, status: int, fault_t: float, names: tuple[str, ...]) -> dict:
    """The metrics of one run (``res`` a Result, possibly truncated by a fault, or None)."""
    nan3 = [float("nan")] * 3
    ok = status == int(SimStatus.OK)
    out = {"status": status}
    if res is None:
        return out
    meta = res.meta
    e1 = res.e1
    if "converged" in names:
        floor = np.maximum(np.abs(e1[0]), CONVERGED_FLOOR)
        out["converged"] = bool(ok and np.all(np.abs(e1[-1]) <= CONVERGED_FRACTION * floor))
    if "fault_time" in names:
        out["fault_time"] = float("nan") if ok else fault_t
    if "settling_time" in names:
        out["settling_time"] = [settling_time(res.t, e1[:, i]) for i in range(3)] if ok else nan3
    if "peak_abs_e1" in names:
        out["peak_abs_e1"] = list(meta["peak_abs_e1"])
    if "final_abs_e1" in names:
        out["final_abs_e1"] = np.abs(e1[-1]).tolist() if ok else nan3
    if "peak_abs_u" in names:
        out["peak_abs_u"] = list(meta["peak_abs_u"])
    if "saturated_fraction" in names:
        out["saturated_fraction"] = list(meta["saturated_fraction"])
    if "amplifier_saturated_fraction" in names:
        out["amplifier_saturated_fraction"] = list(meta["amplifier_saturated_fraction"])
    if "J_c" in names:
        out["J_c"] = composite_cost(model, res)[0] if ok else float("nan")
    return out


def run_one(batch: Batch, variant: ModelFile | None, initial: tuple) -> tuple[dict, str]:
    """(metrics, message) of one run: the message is empty for a completed run, else the
    one line of the fault or refusal."""
    if variant is None:  # the variant itself was refused
        return {"status": REFUSED}, "the variant was refused"
    try:
        x0 = initial_vector(variant, batch.scenario, initial)
        res = simulate(variant, batch.scenario, reference=batch.reference, t_end=batch.t_end, dt=batch.dt,
                       integrator=batch.integrator, record_every=batch.record_every, x0=x0, quick_build=batch.quick_build)
        return metrics_of(variant, res, int(SimStatus.OK), float("nan"), batch.metrics), ""
    except SimulationFault as fault:
        res = fault.result
        code = _CODE_OF_TEXT.get(res.meta["status"], int(SimStatus.KERNEL_ERROR)) if res is not None else REFUSED
        t = res.meta["fault"]["t"] if res is not None else float("nan")
        return metrics_of(variant, res, code, t, batch.metrics), str(fault)
    except BuildError as exc:
        return {"status": BUILD_FAILED}, str(exc)
    except InputError as exc:
        return {"status": REFUSED}, str(exc)


def run_batch(batch: Batch) -> list[tuple[int, dict, str]]:
    """Run every run of ``batch``: [(flat index, metrics, message)], in the batch's order.
    Metrics are deterministic (no wall times), so a batch rerun elsewhere gives the same."""
    try:
        variant = _variant(batch.model, batch.build, batch.label)
    except InputError:
        variant = None
    return [(flat, *run_one(batch, variant, initial)) for flat, initial in batch.runs]


# The local pool's workers (afmgen.sweep.engine.LocalPool). Ctrl-C reaches every process
# of the terminal's process group; the workers ignore it (and so do the compilers they
# start), and the driver alone decides: it stops them with SIGTERM. A worker stopped in
# Python code unwinds its batch first (a compiler it waits for is killed, temporary cache
# folders and files are removed); one inside a C call dies at once by SIGKILL after a
# short grace. Nothing of a stopped batch is stored: the driver writes only whole batches.
STOPPED_EXIT = 143  # a stopped worker's exit status (128 + SIGTERM)
_IN_TASK = [False]


class Stopped(BaseException):
    """The driver stopped this worker (SIGTERM) while it ran a batch."""


def _on_sigterm(signum, frame):
    if _IN_TASK[0]:
        raise Stopped
    os._exit(STOPPED_EXIT)


def pool_init() -> None:
    """The initializer of a local pool's worker process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)


def pool_ready() -> None:
    """Nothing: a process forked to learn that the fork server is ready."""


def pool_task(fn, batch: Batch):
    """``fn(batch)`` in a local pool's worker; a stopped worker exits when its batch has unwound."""
    _IN_TASK[0] = True
    try:
        return fn(batch)
    except Stopped:
        os._exit(STOPPED_EXIT)
    finally:
        _IN_TASK[0] = False


def timed_batch(batch: Batch) -> tuple[list[tuple[int, dict, str]], float]:
    """``run_batch`` and its wall time on the worker [s] (the bench compares it with the
    wall time the caller sees)."""
    t0 = time.perf_counter()
    out = run_batch(batch)
    return out, time.perf_counter() - t0
