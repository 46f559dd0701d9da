"""Build stage: compile a scenario's generated C into a shared library, cached by content.

A cache entry is a folder ``<cache>/<key>/`` holding the generated files, ``lib.so`` and
``build.json`` (the compiler command, and the sha256 of every file). The key hashes what
determines the library: the scenario's description (``design.json``), the templates and
the code generator that prints them, CasADi's version, the compiler and its flags. An
unchanged description is neither regenerated nor recompiled, and editing a module that
does not print code (figures, reports) rebuilds nothing. An entry is never written to
after it is validated: results derived from a build (stability bounds, peaks) live in
their own cache (``afmgen.run.derived``). Entries are made as every entry of
``afmgen.cache`` is (``afmgen.cache.publish_folder``): built in a temporary folder and
renamed into place under the entry's file lock, so two processes building the same
scenario compile it once, the other waiting, and never load a half-written library; an
entry whose ``lib.so`` does not match its recorded hash is rebuilt.

A design whose continuous or sampled loop is unstable (``afmgen.design.safety``) is not
built (InputError) unless ``force``; the numbers of that check live in the derived-results
cache, so it costs a file read after the first time.

Compilation is strict IEEE (no -ffast-math, -ffp-contract=off) so results do not depend
on the optimiser. The ensemble loop (``<p>_ensemble.c``) is a library of its own (target
"ensemble", built on the first ``simulate_many``) compiled with ENSEMBLE_CFLAGS (-O3 and
-march=native, for the vector units of this machine, and 512-bit vectors where the
compiler takes the flag; still -ffp-contract=off, so each lane computes what the scalar
loop computes, docs/ensembles.md); what -march=native means here is part of the cache
key. A build for a run of milliseconds (a sweep's variant, built for one or a few short
runs) can be compiled unoptimised (``quick``, QUICK_CFLAGS): about 0.2 s instead of 0.6 s
to build, a few times slower to run, and bit for bit the same results, because the
arithmetic is the same IEEE operations in the same order at every optimisation level.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Union

from afmgen import cache
from afmgen.cache import installed_version, memo
from afmgen.design import safety
from afmgen.errors import BuildError
from afmgen.files import source_fingerprint
from afmgen.paths import PACKAGE_DIR, TEMPLATE_DIR
from afmgen.run.derived import cached

if TYPE_CHECKING:
    from afmgen.design.description import Description
    from afmgen.run.record import RunRecord

    Described = Union[Description, RunRecord]

CFLAGS = ["-O2", "-std=c99", "-fPIC", "-ffp-contract=off"]
QUICK_CFLAGS = ["-O0", "-std=c99", "-fPIC", "-ffp-contract=off"]
# the later -O3 wins; then -march, see ensemble_flags. -fno-trapping-math lets the compiler
# evaluate both arms of the lane kernels' selects (their arithmetic may raise an IEEE flag
# that nothing reads): without it GCC vectorises them only with AVX-512's masked
# operations. It changes no result (every value is the IEEE one; the lanes are checked
# against <p>_simulate bit for bit), unlike -ffast-math, which stays off.
ENSEMBLE_CFLAGS = [*CFLAGS, "-O3", "-fno-trapping-math"]
# used with -march=native when the compiler takes it (x86: GCC's default for AVX-512 CPUs is
# 256-bit vectors)
ENSEMBLE_WIDE = ["-mprefer-vector-width=512"]
# The ensemble's target processor: $AFMGEN_ENSEMBLE_MARCH (a -march value such as haswell,
# to build for AVX2 without AVX-512 on any x86 machine that runs it), else native.
ENSEMBLE_MARCH_ENV = "AFMGEN_ENSEMBLE_MARCH"
_ENSEMBLE_FLAGS = memo("afmgen.run.build.ensemble_flags")  # compiler -> the ensemble's flags


def ensemble_flags() -> list[str]:
    """ENSEMBLE_CFLAGS with -march (ENSEMBLE_MARCH_ENV, else native), and ENSEMBLE_WIDE for a
    native build when the compiler accepts it; BuildError for a -march the compiler refuses."""
    cc = compiler()
    march = os.environ.get(ENSEMBLE_MARCH_ENV) or "native"
    key = (cc, march)
    if key not in _ENSEMBLE_FLAGS:
        def takes(flags: list[str]) -> bool:
            try:
                return subprocess.run([cc, *flags, "-Werror", "-E", "-x", "c", os.devnull], capture_output=True,
                                      timeout=60).returncode == 0
            except (OSError, subprocess.TimeoutExpired):
                return False

        if not takes([f"-march={march}"]):
            raise BuildError(f"{ENSEMBLE_MARCH_ENV}: the compiler {cc!r} does not take -march={march}")
        wide = march == "native" and takes(ENSEMBLE_WIDE)
        _ENSEMBLE_FLAGS[key] = ENSEMBLE_CFLAGS + [f"-march={march}"] + (ENSEMBLE_WIDE if wide else [])
    return _ENSEMBLE_FLAGS[key]
ENSEMBLE_SUFFIX = "_ensemble.c"


_FOUND = memo("afmgen.run.build.found")  # (CC, PATH) pairs whose compiler this process has found -> True


def ensemble_vector_bits() -> int:
    """The SIMD width (bits) the ensemble's flags target: 512 (AVX-512 with 512-bit vectors
    preferred), 256 (AVX2 or AVX), 128 (SSE2, NEON), from the compiler's predefined macros."""
    flags = ensemble_flags()
    try:
        out = subprocess.run([compiler(), *flags, "-dM", "-E", "-x", "c", os.devnull], capture_output=True, text=True,
                             timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return 0
    if "__AVX512F__" in out and any(f.endswith("=512") for f in flags):
        return 512
    return 256 if "__AVX__" in out else 128


def compiler() -> str:
    cc = os.environ.get("CC", "cc")
    where = (cc, os.environ.get("PATH", ""))
    if where not in _FOUND:
        if shutil.which(cc) is None:
            raise BuildError(f"build: C compiler {cc!r} not found (install gcc or clang, or set CC)")
        _FOUND[where] = True
    return cc


_PRINTER = memo("afmgen.run.build.printer")  # "sha256" -> the printer's fingerprint


# What decides the printed code besides the description: the templates, the code
# generator, and the tables and helpers it prints from (the C-Python ABI, status codes,
# integrator ids and tableaux, internal units, the axis split of the IMEX solve).
PRINTER_SOURCES = ("codegen/*.py", "abi.py", "modelfile/facts.py", "modelfile/tableaux.py", "design/firmware.py",
                   "design/stability.py")


def _printer_fingerprint() -> str:
    """sha256 of the templates, the printer's modules (PRINTER_SOURCES) and CasADi's version."""
    if "sha256" not in _PRINTER:
        files = [f for pattern in PRINTER_SOURCES for f in sorted(PACKAGE_DIR.glob(pattern))]
        files += sorted(TEMPLATE_DIR.glob("*.j2"))
        _PRINTER["sha256"] = hashlib.sha256((source_fingerprint(*files) + installed_version("casadi")).encode()).hexdigest()
    return _PRINTER["sha256"]


def _cpu_signature() -> str | None:
    """The first processor's model and flags (what -march=native decides on), or None where
    the system does not say (then the compiler is asked in every process)."""
    try:
        with open("/proc/cpuinfo") as fh:
            block = fh.read(65536).split("\n\n", 1)[0]
    except OSError:
        return None
    keep = [line for line in block.splitlines() if line.split(":")[0].strip() in ("vendor_id", "model name", "flags", "Features", "CPU part")]
    return "\n".join(keep) or None


def _compiler_identity(cc: str) -> str:
    """:func:`_ask_compiler`, kept in the derived-results cache under the compiler binary
    (its resolved path, size, modification time and inode) and the processor, so that a
    process on a warm cache does not start the compiler twice to learn what it is."""
    exe, cpu = shutil.which(cc), _cpu_signature()
    if exe is None or cpu is None:
        return _ask_compiler(cc)
    real = os.path.realpath(exe)
    st = os.stat(real)
    return cached(["compiler-identity-v1", cc, real, str(st.st_size), str(st.st_mtime_ns), str(st.st_ino), cpu],
                  lambda: _ask_compiler(cc))


def _ask_compiler(cc: str) -> str:
    """The compiler's version, and the target -march=native selects on this machine (the
    driver's expanded command line names the CPU)."""
    out = ""
    for args in (["--version"], ["-march=native", "-###", "-E", "-x", "c", os.devnull]):
        try:
            proc = subprocess.run([cc, *args], capture_output=True, text=True, timeout=60)
            out += proc.stdout + proc.stderr
        except (OSError, subprocess.TimeoutExpired):
            pass
    return cc + "\n" + out


_IDENTITY = memo("afmgen.run.build.identity")  # compiler -> its identity


def compiler_identity() -> str:
    """The identity of the compiler (``$CC``): its version and the target -march=native
    selects here; part of every build key. Asked once per process, and kept in the
    derived-results cache under the compiler binary and the processor."""
    cc = compiler()
    if cc not in _IDENTITY:
        _IDENTITY[cc] = _compiler_identity(cc)
    return _IDENTITY[cc]


# What a build holds: "sim", the closed-loop simulation library (<p>_sim.c and its kernels);
# "ensemble", the ensemble loop <p>_ensemble.c (self-contained, vectorised flags);
# "sampled", the firmware controller library <p>_ctrl*.c with the sampled-data driver
# <p>*_sampled.c and the kernels (afmgen simulate --sampled).
TARGETS = ("sim", "ensemble", "sampled")


def flags(target: str = "sim", quick: bool = False) -> list[str]:
    """The compiler flags of a target's library (``quick``: unoptimised, see the module doc)."""
    if target == "ensemble":
        return ensemble_flags()
    return QUICK_CFLAGS if quick else CFLAGS


def cache_key(desc: Described, target: str = "sim", quick: bool = False) -> str:
    """The build cache key of a scenario: (description, target, printer, compiler, flags).
    The simulation's targets ("sim", "ensemble") hold no firmware, so their key is the
    loop's hash (``loop_sha256``, which a run-time record has as well); "sampled" compiles
    the firmware and takes the whole description's (``sha256``)."""
    identity = compiler_identity()
    what = desc.sha256 if target == "sampled" else desc.loop_sha256
    parts = [what, _printer_fingerprint(), identity, target, " ".join(flags(target, quick))]
    return cache.digest(parts)[:32]


@dataclass(frozen=True)
class Built:
    """A valid cache entry: folder, library path, and the generated-code hash."""

    path: Path
    lib: Path
    code_sha256: str
    wrapper: Path
    cached: bool


def _file_sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


_CHECKED = memo("afmgen.run.build.checked")  # entry -> (its _stamp, Built): entries validated by this process


def _stamp(entry: Path) -> tuple:
    """Identity of every file of an entry (inode, size, modification and change times):
    any write, copy or rename changes the change time at least."""
    with os.scandir(entry) as it:
        files = sorted((f.name, f.stat()) for f in it)
    return tuple((name, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns) for name, st in files)


def _valid(entry: Path) -> Built | None:
    """The entry if every file matches its recorded sha256, else None (rebuild). An entry
    this process has validated is taken again while none of its files changed (_stamp):
    hashing every file costs half a millisecond per run."""
    try:
        stamp = _stamp(entry)
        known = _CHECKED.get(entry)
        if known is not None and known[0] == stamp:
            return known[1]
        built = _hashed(entry)
        if built is not None:
            _CHECKED[entry] = (stamp, built)
        return built
    except OSError:
        return None


def _hashed(entry: Path) -> Built | None:
    """The entry if every file matches its recorded sha256, else None."""
    try:
        info = json.loads((entry / "build.json").read_text())
        lib = entry / "lib.so"
        if _file_sha(lib) != info["lib_sha256"]:
            return None
        for name, sha in info["files"].items():
            if _file_sha(entry / name) != sha:
                return None
        return Built(entry, lib, info["code_sha256"], entry / info["wrapper"], True)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _compiled(files: dict[str, str], target: str) -> list[str]:
    """The C files of ``files`` that the library of ``target`` is compiled from."""
    c = sorted(n for n in files if n.endswith(".c") and not n.startswith("main_"))
    if target == "ensemble":
        return [n for n in c if n.endswith(ENSEMBLE_SUFFIX)]
    if target == "sim":  # the loop and its kernels
        return [n for n in c if not n.endswith(("_ctrl.c", "_ctrl_f32.c", "_sampled.c", ENSEMBLE_SUFFIX))]
    return [n for n in c if n.endswith(("_kernels.c", "_ctrl.c", "_ctrl_f32.c", "_sampled.c"))]


def compile_tree(src: Path, files: dict[str, str], out: Path, log: Path, target: str = "sim",
                 quick: bool = False) -> list[str]:
    """Compile the C sources of ``target`` in ``src`` into the library ``out``; returns the
    compiler command. On failure the compiler's output is kept in ``log`` and the first
    error line is raised as BuildError."""
    return run_compiler(flags(target, quick), src, _compiled(files, target), out, "build", log)


def run_compiler(flags: list[str], folder: Path, sources: list[str], out: Path, what: str,
                 log: Path | None = None, mode: list[str] | None = None) -> list[str]:
    """``cc flags -shared -o out sources -lm`` in ``folder`` (``mode`` replaces
    ``-shared``, e.g. ``["-c"]`` for an object, without -lm); returns the command (with
    the output's file name). On failure BuildError names ``what`` and the compiler's first
    error line (the whole output kept in ``log`` when given)."""
    cc = compiler()
    mode = ["-shared"] if mode is None else mode
    libs = ["-lm"] if mode == ["-shared"] else []
    cmd = [cc, *flags, *mode, "-o", str(out), *sources, *libs]
    try:
        proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=600)
    except OSError as exc:
        raise BuildError(f"{what}: cannot run {cc!r} ({exc.strerror})") from None
    except subprocess.TimeoutExpired:
        raise BuildError(f"{what}: {cc} did not finish within 600 s") from None
    if proc.returncode != 0:
        first = next((line for line in proc.stderr.splitlines() if "error" in line), proc.stderr.strip()[:200])
        if log is not None:
            log.write_text(proc.stderr)
        raise BuildError(f"{what}: {cc} failed: {first}" + (f" (full output: {log})" if log is not None else ""))
    return [cc, *flags, *mode, "-o", out.name, *sources, *libs]


def checked(desc: Described, firmware: bool = True) -> safety.Verdict:
    """``afmgen.design.safety.check`` with its numbers kept in the derived-results cache
    (the abscissa under the key ``afmgen.run.runtime.stable_step`` uses)."""
    return safety.check(desc, cached, firmware=firmware)


def ensure_built(desc: Described, force: bool = False, target: str = "sim", quick: bool = False) -> Built:
    """Return the compiled scenario, generating and compiling it only on a cache miss
    (``quick``: unoptimised, for short runs; see the module doc). ``desc`` is a
    Description, or for the simulation's targets a run-time record
    (``afmgen.run.record``), whose description is built only on a miss. The simulation's
    targets render the simulation's files alone (no firmware: it is not computed).

    A design whose continuous loop is unstable (``checked``) raises InputError unless
    ``force``; forced, its files carry the warning in their banners. The "sim" library
    holds the simulation only, so the firmware's sampled loop is checked where the
    firmware library is used: by ``generate``, which delivers it, and for the "sampled"
    target, which runs it."""
    warning = safety.refuse(checked(desc, firmware=target == "sampled"), "build", force)
    root = cache.root()
    if quick:  # an optimised build of the same code, when there is one, is as exact and faster
        hit = _valid(root / cache_key(desc, target))
        if hit is not None:
            return hit
    key = cache_key(desc, target, quick)

    def fill(folder: Path) -> None:
        _write_build(folder, desc, warning, target, quick, root / f"{key}.compile.log")

    built, was_there = cache.publish_folder(root / key, fill, _valid)  # locked; renamed into place when complete
    if built is None:
        raise BuildError(f"build: cache entry {key} is not valid after building")
    return built if was_there else Built(built.path, built.lib, built.code_sha256, built.wrapper, False)


def _write_build(folder: Path, desc: Described, warning: str, target: str, quick: bool, log: Path) -> None:
    """Render the files of ``target`` into the empty ``folder``, compile its library
    ``lib.so`` and record ``build.json`` (what ``_valid`` checks)."""
    from afmgen.codegen import code_hash, render, render_simulation  # noqa: PLC0415  (the printer, only on a miss)
    from afmgen.codegen.sampled_driver import sources as sampled_sources  # noqa: PLC0415

    from afmgen.run.record import RunRecord  # noqa: PLC0415

    full = desc.description() if isinstance(desc, RunRecord) else desc  # a record: its description now
    if target == "sampled":
        files = {**render(full, warning), **sampled_sources(full)}
    else:
        files = render_simulation(full, warning)
    for name, text in files.items():
        (folder / name).write_text(text)
    cmd = compile_tree(folder, files, folder / "lib.so", log, target, quick)
    wrapper = next(n for n in files if n.endswith("_wrapper.py"))
    info = {
        "command": cmd,
        "lib_sha256": _file_sha(folder / "lib.so"),
        "code_sha256": code_hash(files),
        "wrapper": wrapper,
        "files": {n: _file_sha(folder / n) for n in sorted(files)},
    }
    (folder / "build.json").write_text(json.dumps(info, indent=1))
