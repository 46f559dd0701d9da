"""Sweep stage, the driver: plan batches, hand them to an executor, store what comes back.

One code path serves every place a sweep runs. :func:`executor` gives an object with
``start()``, ``submit(fn, batch)``, ``as_completed(futures)``, ``finished(futures)``,
``lost_worker(exc)``, ``worker_pids()``, ``workers`` and ``close(cancel)``:

* the local default, a process pool over every core (``concurrent.futures``, started by
  a fork server, so the workers start from a clean interpreter); no cluster, no server;
* ``local:N``, a ``dask.distributed.LocalCluster`` of N single-threaded worker processes;
* any other address, an existing ``dask.distributed`` scheduler.

Each task is :func:`afmgen.sweep.worker.run_batch` on a :class:`~afmgen.sweep.worker.Batch`:
runs of one build variant, enough of them that a task lasts at least about
``MIN_BATCH_S`` (Dask's per-task overhead is milliseconds). The driver is the only
writer of the store: each finished batch is written at once (``afmgen.sweep.store``),
so an interruption loses only the batches in flight. A batch lost with its worker is
rerun: Dask reschedules it, and the local pool is restarted with the batches not yet
stored.

Ctrl-C (SIGINT) stops a sweep at once: the driver stores the batches already back (it
defers the signal while it writes one, so a batch is stored whole or not at all), stops
the local pool's workers (SIGTERM, then SIGKILL after ``STOP_GRACE_S``: a worker inside
a long C call cannot stop sooner), writes the CSV and raises KeyboardInterrupt; signals
that follow while it stops are ignored. The workers themselves ignore SIGINT (it reaches
the whole process group of a terminal).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import multiprocessing
import multiprocessing.connection
import multiprocessing.forkserver
import multiprocessing.resource_tracker
import os
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afmgen.errors import InputError
from afmgen.modelfile.facts import INTEGRATOR
from afmgen.sweep import store
from afmgen.sweep.spec import Sweep, variant_label
from afmgen.sweep.worker import STATUS_NAMES, Batch, pool_init, pool_ready, pool_task, run_batch

MIN_BATCH_S = 0.1  # s: the shortest task worth its scheduling overhead
MAX_BATCH_S = 5.0  # s: the longest, so that an interruption loses little and the load spreads
STEP_COST_S = 1.7e-7  # s: estimated cost of one loop step (nonlinear, RK4: 0.17 s per 1e6 steps here)
# s of wall time per s simulated by an adaptive method, by (method, the loop has an observer),
# about twice what the thesis runs of 1 ms measure, transient included (etd3: nonlinear 7,
# combined-hgo 44; dopri54: nonlinear 21, and an observer loop ~1e4, its step held at the
# observer's stability bound; auto: nonlinear 5, pd 2)
ADAPTIVE_COST = {("etd3", False): 20.0, ("etd3", True): 100.0, ("dopri54", False): 50.0, ("dopri54", True): 2e4,
                 ("auto", False): 10.0}
RUN_OVERHEAD_S = 5e-3  # s: the cost of a run besides its steps (arguments, tables, rows, metrics)
BUILD_COST_S = 1.0  # s: estimated cost of describing and compiling a variant, once per worker
# A variant whose runs together are estimated to cost less than QUICK_RUN_S is compiled
# unoptimised (afmgen.run.build, quick): that saves about 0.4 s of compiling and costs a
# few times the (short) run time, with the same results bit for bit.
QUICK_RUN_S = 0.1
CONNECT_TIMEOUT_S = 5  # s: waiting for a scheduler before --scheduler is reported unreachable
LOCAL_RESTARTS = 3  # times the local pool is restarted after losing a worker
STOP_GRACE_S = 0.25  # s: a stopped local worker's time to unwind its batch before SIGKILL


def plan(sweep: Sweep, todo, workers: int) -> list[Batch]:
    """Batches of the runs ``todo`` (flat indices): runs of one (scenario, build variant)
    only, each batch about ``clip(total / (4 workers), MIN_BATCH_S, MAX_BATCH_S)`` long by
    the step-cost estimate, so there are several tasks per worker to balance the load."""
    groups: dict[tuple, list] = {}
    for flat in todo:
        scenario, vals, _ = sweep.point(int(flat))
        build, initial = sweep.changes(vals)
        key = (scenario, tuple(sorted(build.items())))
        groups.setdefault(key, []).append((int(flat), tuple(sorted(initial.items()))))
    cost = {s: run_cost(sweep, s) for s in sweep.scenarios}
    total = sum(cost[s] * len(runs) for (s, _), runs in groups.items()) + BUILD_COST_S * len(groups)
    target = min(max(total / (4 * max(workers, 1)), MIN_BATCH_S), MAX_BATCH_S)
    batches = []
    for (scenario, build), runs in groups.items():
        per = max(1, math.ceil(target / cost[scenario]))
        quick = cost[scenario] * len(runs) < QUICK_RUN_S
        for i in range(0, len(runs), per):
            batches.append(Batch(sweep.model, scenario, build, variant_label(dict(build)), tuple(runs[i:i + per]),
                                 sweep.reference, sweep.t_end, sweep.dt, sweep.integrator,
                                 sweep.record_every_for(scenario), sweep.metrics, quick))
    return batches


def run_cost(sweep: Sweep, scenario: str) -> float:
    """Estimated wall time of one run of ``scenario`` [s]: by its steps for a fixed-step
    method, by its simulated time for an adaptive one."""
    sc = sweep.model.scenario(scenario)
    integrator = sweep.integrator or sc.options.integrator
    if INTEGRATOR[integrator].adaptive:
        return RUN_OVERHEAD_S + sweep.t_end * ADAPTIVE_COST[(integrator, sc.observer is not None)]
    return RUN_OVERHEAD_S + sweep.run_steps(scenario) * STEP_COST_S


class LocalPool:
    """Every core of this machine, as a process pool (no cluster, no server)."""

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(["afmgen.sweep.worker"])
        self._pool = None

    def _ensure(self):
        if self._pool is None:
            # the fork server starts with SIGINT blocked, and so does every worker it forks
            # (the mask is inherited): Ctrl-C reaches the whole process group, even while
            # the server imports the worker's modules, and only the driver acts on it. The
            # resource tracker first: starting it unblocks SIGINT in the caller.
            multiprocessing.resource_tracker.ensure_running()
            old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                multiprocessing.forkserver.ensure_running()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
            # wait here, where an interruption is harmless, until the server has imported
            # the worker's modules: the workers are then started at once (with the
            # interruption deferred: a worker started for a pool already gone fails loudly)
            probe = self._ctx.Process(target=pool_ready, daemon=True)
            probe.start()
            probe.join()
            self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx, initializer=pool_init)
        return self._pool

    def start(self):
        """Start the pool, before batches are submitted."""
        self._ensure()

    def submit(self, fn, batch):
        return self._ensure().submit(pool_task, fn, batch)

    def finished(self, futures) -> list:
        """The futures of ``futures`` whose results are here (to store on an interruption)."""
        return [f for f in futures if f.done() and not f.cancelled() and f.exception(timeout=0) is None]

    def as_completed(self, futures):
        return cf.as_completed(futures)

    def lost_worker(self, exc: BaseException) -> bool:
        """True when ``exc`` says a worker process died (its pool is then unusable)."""
        return isinstance(exc, cf.process.BrokenProcessPool)

    def restart(self):
        self.close()
        self._ensure()

    def worker_pids(self) -> list[int]:
        return list(self._pool._processes) if self._pool is not None else []

    def _stop_workers(self):
        """SIGTERM every worker; SIGKILL those still running ``STOP_GRACE_S`` later."""
        procs = list((self._pool._processes or {}).values())
        for p in procs:
            with contextlib.suppress(OSError):
                os.kill(p.pid, signal.SIGTERM)
        waiting = {p.sentinel: p for p in procs}
        deadline = time.monotonic() + STOP_GRACE_S
        while waiting and (left := deadline - time.monotonic()) > 0:
            for s in multiprocessing.connection.wait(list(waiting), left):
                waiting.pop(s)
        for p in waiting.values():
            with contextlib.suppress(OSError):
                os.kill(p.pid, signal.SIGKILL)

    def close(self, cancel: bool = False):
        """Shut the pool down: after its work (``cancel`` False), or at once, its workers
        stopped and what they ran dropped (``cancel`` True: an interruption or an error)."""
        if self._pool is not None:
            if cancel:
                self._stop_workers()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskCluster:
    """A ``dask.distributed`` client: of a ``LocalCluster`` started here (``local:N``),
    or of the scheduler at ``address``."""

    def __init__(self, address: str):
        import logging  # noqa: PLC0415

        from distributed import Client, LocalCluster  # noqa: PLC0415  (only --scheduler needs Dask)

        self.cluster = None
        if address.startswith("local:"):
            n = address.partition(":")[2]
            if not n.isdigit() or int(n) < 1:
                raise InputError(f"--scheduler: local:N needs N an integer >= 1, got {address!r}")
            self.cluster = LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--scheduler: cannot reach a Dask scheduler at {address!r} "
                                 f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
        self.workers = max(1, sum(self.client.nthreads().values()))

    def submit(self, fn, batch):
        return self.client.submit(fn, batch, pure=False)

    def as_completed(self, futures):
        from distributed import as_completed  # noqa: PLC0415

        return as_completed(list(futures))

    def lost_worker(self, exc: BaseException) -> bool:
        return False  # Dask reruns the tasks of a lost worker itself

    def start(self):
        pass  # the cluster is up

    def finished(self, futures) -> list:
        return []  # the results of a cluster's tasks are on its workers: an interruption keeps what is stored

    def worker_pids(self) -> list[int]:
        return list(self.client.run(os.getpid).values())

    def close(self, cancel: bool = False):
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None


def executor(scheduler: str | None, workers: int | None = None):
    """The local pool (``scheduler`` None) or a Dask client (InputError when unreachable)."""
    if scheduler is None:
        return LocalPool(workers)
    if not isinstance(scheduler, str) or not scheduler:
        raise InputError(f"--scheduler: must be a scheduler address or local:N, got {scheduler!r}")
    return DaskCluster(scheduler)


@dataclass
class Outcome:
    """What one ``afmgen sweep`` did: runs written now, runs already stored, the status
    counts of the written runs, the first message of each kind of fault, wall time [s]."""

    written: int = 0
    already: int = 0
    total: int = 0
    counts: Counter = field(default_factory=Counter)
    messages: dict = field(default_factory=dict)
    wall_s: float = 0.0
    batches: int = 0


class Interruption:
    """SIGINT in the driver while a sweep runs (main thread only, and only where SIGINT
    has Python's default handler): KeyboardInterrupt at once, except in a ``deferred``
    block (a batch written, so that it is stored whole; workers started), then right
    after it; once raised, the signals that follow are ignored until the sweep has stopped."""

    def __init__(self):
        self.deferring = self.pending = self.stopping = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _handler(self, signum, frame):
        if self.stopping:
            return
        if self.deferring:
            self.pending = True
            return
        self.stopping = True
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self):
        """A block an interruption must not cut (a batch written, workers started): it
        takes effect at the end of the block."""
        self.deferring = True
        try:
            yield
        finally:
            self.deferring = False
        if self.pending and not self.stopping:
            self.stopping = True
            raise KeyboardInterrupt


def execute(sweep: Sweep, folder: Path, ex, resume: bool = False, progress: bool = False, on_batch=None,
            interruption: Interruption | None = None) -> Outcome:
    """Run the runs of ``sweep`` that ``folder``'s store lacks on ``ex`` (see
    :func:`executor`), writing each finished batch. ``on_batch(outcome, ex)`` is called
    after each write (the tests interrupt a sweep and kill workers from it). On
    KeyboardInterrupt the batches whose results are here are stored before it propagates."""
    t0 = time.perf_counter()
    folder = Path(folder)
    guard = interruption or Interruption()
    if not store.check_resumable(sweep, folder, resume):
        folder.mkdir(parents=True, exist_ok=True)
        store.create(sweep, folder)
    todo = store.missing(sweep, folder)
    out = Outcome(already=sweep.size - len(todo), total=sweep.size)
    writer = store.Writer(sweep, folder)
    pending = {i: b for i, b in enumerate(plan(sweep, todo, ex.workers))}
    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=sweep.size, initial=out.already, unit="run", desc=sweep.name, file=sys.stderr)
    futures: dict = {}

    def store_batch(fut):
        results = fut.result()
        with guard.deferred():
            writer.write(results)
        del pending[futures[fut]]
        out.written += len(results)
        out.batches += 1
        for _, metrics, message in results:
            name = STATUS_NAMES[metrics["status"]]
            out.counts[name] += 1
            if message:
                out.messages.setdefault(name, message)
        if bar is not None:
            bar.update(len(results))

    restarts = 0
    try:
        while pending:
            ex.start()
            with guard.deferred():
                futures = {ex.submit(run_batch, b): i for i, b in pending.items()}
            try:
                for fut in ex.as_completed(futures):
                    store_batch(fut)
                    if on_batch is not None:
                        on_batch(out, ex)
            except Exception as exc:
                if not ex.lost_worker(exc) or restarts >= LOCAL_RESTARTS:
                    raise
                restarts += 1
                ex.restart()  # the batches not yet stored go to a fresh pool
    except KeyboardInterrupt:
        guard.stopping = True
        for fut in ex.finished(futures):  # back, not yet stored: kept
            if futures[fut] in pending:
                store_batch(fut)
        ex.close(cancel=True)
        raise
    except BaseException:
        ex.close(cancel=True)
        raise
    finally:
        if bar is not None:
            bar.close()
        out.wall_s = time.perf_counter() - t0
    return out


def run_sweep(sweep: Sweep, folder: str | Path, scheduler: str | None = None, resume: bool = False,
              progress: bool = False, on_batch=None, workers: int | None = None) -> Outcome:
    """``afmgen sweep``: run ``sweep`` into ``folder`` (``sweep.zarr``, ``sweep.csv``,
    ``sweep.toml``) locally or on ``scheduler``; the CSV is written also when interrupted."""
    folder = Path(folder)
    if (folder / store.STORE).exists():
        store.check_resumable(sweep, folder, resume)  # before a cluster is started
    with Interruption() as guard:
        ex = executor(scheduler, workers)
        try:
            return execute(sweep, folder, ex, resume=resume, progress=progress, on_batch=on_batch, interruption=guard)
        except KeyboardInterrupt:
            guard.stopping = True
            raise
        finally:
            ex.close()
            if (folder / store.STORE).exists():
                store.write_csv(folder)


def status_counts(ds) -> dict[str, int]:
    """{status name: runs} of a stored sweep."""
    vals, counts = np.unique(ds["status"].values, return_counts=True)
    return {STATUS_NAMES.get(int(v), str(int(v))): int(c) for v, c in zip(vals, counts)}
