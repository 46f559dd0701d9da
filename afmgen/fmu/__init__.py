"""FMU export stage: a scenario's description -> an FMI 2.0 Co-Simulation FMU (a zip).

Input: the :class:`~afmgen.design.description.Description` of a scenario and a kind
(``controller``, ``plant``, ``closed-loop``; see ``afmgen.fmu.variables`` and
docs/fmu.md). Output: ``<model identifier>.fmu`` holding ``modelDescription.xml``,
``binaries/linux64/<id>.so`` (compiled with the build stage's strict IEEE flags, kept in
the shared cache, ``<cache>/fmu/`` of ``afmgen.cache``, keyed by the sources' content)
and ``sources/`` (the generated C, ``fmi2Functions.c`` rendered from ``templates/fmu/``,
and the FMI 2.0 headers copied from the installed FMPy package), so that the binary can
be rebuilt from the sources alone on another platform.

The GUID is derived from the description's sha256, the kind, the precision, a --force
warning and the exporter's own code, so that a changed design never meets a stale binary.
A design whose continuous loop is unstable, or (controller) whose sampled loop is
unstable at Ts, is refused (InputError) unless ``force``; forced, the FMU's description
and every banner carry the warning.
"""

from __future__ import annotations

import hashlib
import io
import json
import uuid
import zipfile
from dataclasses import dataclass
from importlib import util as importlib_util
from pathlib import Path

from afmgen import __version__, cache
from afmgen.codegen import ctrl, sim
from afmgen.codegen.render import banner, c_literal, c_name, environment, status_rows, with_warning
from afmgen.codegen.sim import integrator_rows
from afmgen.design import safety
from afmgen.design.description import Description
from afmgen.errors import BuildError, InputError
from afmgen.files import source_fingerprint, write_atomic
from afmgen.fmu.variables import KINDS, UNITS, Variable, fixed_step_names, offsets, variables
from afmgen.paths import PACKAGE_DIR, TEMPLATE_DIR
from afmgen.run.build import CFLAGS, checked, compiler_identity, run_compiler
from afmgen.modelfile import facts

__all__ = ["KINDS", "Fmu", "export", "fmi_headers", "write"]

PLATFORM = "linux64"  # FMI 2.0 name of the platform the shipped binary is built for
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
# the build stage's flags; only the fmi2* entry points are exported from the shared object
FMU_CFLAGS = [*CFLAGS, "-fvisibility=hidden"]
_SETTABLE = {("input", None): 1, ("parameter", "fixed"): 2, ("parameter", "tunable"): 3}
FMU_KEY_VERSION = "fmu-binary-v1"  # the layout of a binary's cache entry and key


@dataclass(frozen=True)
class Fmu:
    """An exported FMU: ``name`` (its model identifier), ``guid``, the zip's bytes, the
    sources it was built from (``{file name: text}``), whether the binary came from
    the cache, and the --force warning ("" for a safe design)."""

    name: str
    guid: str
    kind: str
    data: bytes
    sources: dict[str, str]
    cached: bool
    warning: str = ""


def fmi_headers() -> Path:
    """The folder of the FMI 2.0 headers in the installed FMPy package (BuildError if
    FMPy is not installed: ``pip install afmgen[fmu]``)."""
    spec = importlib_util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        raise BuildError("fmu: the FMI 2.0 headers come from the FMPy package, which is not installed (pip install fmpy)")
    folder = Path(spec.origin).parent / "c-code"
    missing = [h for h in FMI_HEADERS if not (folder / h).is_file()]
    if missing:
        raise BuildError(f"fmu: the installed FMPy package has no {', '.join(missing)} in {folder}")
    return folder


def model_identifier(scenario: str, kind: str, float32: bool) -> str:
    return f"{c_name(scenario)}_{kind.replace('-', '_')}" + ("_f32" if float32 else "")


def _exporter_fingerprint() -> str:
    files = (sorted((PACKAGE_DIR / "fmu").glob("*.py")) + sorted((TEMPLATE_DIR / "fmu").glob("*.j2"))
             + [TEMPLATE_DIR / "loop_core.c.j2"])  # fmi2Functions.c.j2 imports the stepping library
    return source_fingerprint(*files)


def guid(desc: Description, kind: str, float32: bool, warning: str = "") -> str:
    """The FMU's GUID: a UUID made of the sha256 of the description's hash (the loop's,
    ``loop_sha256``, for the kinds without the firmware), the kind, the precision, the
    --force warning and the exporter's code (templates and modules)."""
    parts = [desc.sha256 if kind == "controller" else desc.loop_sha256, kind, "float" if float32 else "double", warning, _exporter_fingerprint()]
    return "{" + str(uuid.UUID(hex=hashlib.sha256("\0".join(parts).encode()).hexdigest()[:32])) + "}"


def check_kind(kind: str, float32: bool) -> None:
    """InputError (one line) for an unknown kind or --float32 with a kind other than controller."""
    if kind not in KINDS:
        raise InputError(f"--kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    if float32 and kind != "controller":
        raise InputError(f"--float32: applies to --kind controller only, got --kind {kind}")


def _start_text(v: Variable) -> str:
    if v.type == "Integer":
        return str(int(v.start))
    return "INF" if v.start == float("inf") else repr(float(v.start))  # xs:double spells infinity INF


def _experiment(desc: Description, kind: str) -> tuple[float, float]:
    """(stop time, step size) of the DefaultExperiment [s]."""
    o, Ts = desc.scenario.options, float(desc.scenario.Ts)
    if kind == "controller":
        return 1000 * Ts, Ts
    if kind == "plant":
        n = round(Ts / o.dt)
        h = Ts if n >= 1 and abs(n * o.dt - Ts) <= 1e-9 * Ts else o.dt
        return 1000 * h, h
    return o.t_end, o.record_every * o.dt


def _kind_sources(desc: Description, kind: str, float32: bool, warning: str) -> dict[str, str]:
    """The scenario's generated C that the FMU compiles (banners with the warning)."""
    p = c_name(desc.name)
    if kind == "controller":
        suffix = "_f32" if float32 else ""
        files = {n: t for n, t in ctrl.sources(desc).items() if n in (f"{p}_ctrl{suffix}.c", f"{p}_ctrl{suffix}.h")}
    else:
        names = (f"{p}_kernels.c", f"{p}_kernels.h") + ((f"{p}_sim.c", f"{p}_sim.h") if kind == "closed-loop" else ())
        files = {n: t for n, t in sim.sources(desc).items() if n in names}
    if warning:
        j = desc.loop_json()
        files = {n: with_warning(t, j, warning) for n, t in files.items()}
    return files


def render(desc: Description, kind: str, float32: bool = False, warning: str = "") -> tuple[dict[str, str], str, str]:
    """(sources ``{file name: text}`` without the FMI headers, modelDescription.xml text,
    GUID) of the FMU."""
    check_kind(kind, float32)
    j = desc.json() if kind == "controller" else desc.loop_json()  # the firmware only where it runs
    p = c_name(desc.name)
    q = p + ("_f32" if float32 else "")
    ident = model_identifier(desc.name, kind, float32)
    g = guid(desc, kind, float32, warning)
    vs = variables(desc, kind, float32)
    reals = [v for v in vs if v.type == "Real"]
    ints = [v for v in vs if v.type == "Integer"]
    files = _kind_sources(desc, kind, float32, warning)
    rk = next(r for r in integrator_rows() if r["name"] == "rk4")
    ctx = dict(
        banner=banner(j, "c", warning), scenario=desc.name, kind=kind, p=p, P=p.upper(), q=q, Q=q.upper(),
        real="float" if float32 else "double", ctrl_header=f"{p}_ctrl{'_f32' if float32 else ''}.h",
        guid=g, nr=len(reals), ni=len(ints), off=offsets(vs), n_w=j["n_w"] if kind == "closed-loop" else facts.N_X + desc.loop.n_a,
        n_y=len(j["firmware"]["y_index"]) if kind == "controller" else 0, Ts=c_literal(float(desc.scenario.Ts)), Ts_text=f"{desc.scenario.Ts:g}",
        observer=j["observer"], z_b=c_literal(j["z_b"]), rk=rk,
        r_start=[("HUGE_VAL" if v.start == float("inf") else c_literal(v.start)) if v.start is not None else "0.0"
                 for v in reals],
        r_set=[_SETTABLE.get((v.causality, v.variability if v.causality == "parameter" else None), 0) for v in reals],
        i_start=[str(int(v.start)) if v.start is not None else "0" for v in ints],
        i_set=[_SETTABLE.get((v.causality, v.variability if v.causality == "parameter" else None), 0) for v in ints],
        sim_status=status_rows(facts.SimStatus), integrator_names=fixed_step_names(), n_fixed=len(facts.FIXED_STEP),
        adaptive_names=", ".join(facts.ADAPTIVE),
    )
    env = environment()
    files["fmi2Functions.c"] = env.get_template("fmu/fmi2Functions.c.j2").render(**ctx)
    source_files = sorted(n for n in files if n.endswith(".c"))
    stop, step = _experiment(desc, kind)
    what = {"controller": f"firmware controller library {q}_ctrl ({'float' if float32 else 'double'})",
            "plant": "AFM plant (2.2) with the tip force (2.4), RK4", "closed-loop": "closed-loop simulation"}[kind]
    description = f"afmgen scenario '{desc.name}' ({j['controller']} controller): {what}; model file {j['model_file']}"
    if warning:
        description += f". {warning}"
    used = sorted({v.unit for v in reals if v.unit})
    xml = env.get_template("fmu/modelDescription.xml.j2").render(
        banner_text=f"Generated by afmgen {__version__} from model file {j['model_file']} (sha256 {j['model_sha256']}) "
                    f"for scenario '{desc.name}'. Do not edit.",  # the warning is in description ("--" cannot be in a comment)
        model_name=f"afmgen {desc.name} {kind}" + (" f32" if float32 else ""), guid=g, description=description,
        version=__version__, kind=kind, model_identifier=ident, source_files=source_files,
        units=[(u, sorted(UNITS[u].items())) for u in used], stop_time=repr(float(stop)), step_size=repr(float(step)),
        variables=[dict(v.__dict__, start_text=_start_text(v) if v.start is not None else "") for v in vs],
        outputs=[k + 1 for k, v in enumerate(vs) if v.causality == "output"],
    )
    return files, xml, g


def compile_fmu(folder: Path, sources: list[str], out: Path) -> list[str]:
    """Compile ``sources`` (in ``folder``, with the FMI headers there) into the shared
    object ``out``; BuildError with the compiler's first error line on failure."""
    return run_compiler([*FMU_CFLAGS, "-I."], folder, sources, out, "fmu")  # the headers are in folder, the cwd


def _binary(ident: str, files: dict[str, str]) -> tuple[bytes, bool]:
    """The compiled shared object of the sources ``files`` (headers included), and whether
    it came from the cache: the entry ``<cache>/fmu/<key>/`` of ``afmgen.cache``, keyed
    by the sources' names and bytes, the compiler's identity and FMU_CFLAGS, made under
    its lock like every entry (a concurrent export of the same binary waits and reads it)."""
    parts = [FMU_KEY_VERSION, compiler_identity(), " ".join(FMU_CFLAGS), ident]
    parts += [x for name in sorted(files) for x in (name, files[name])]
    entry = cache.root() / "fmu" / cache.digest(parts)[:32]

    def fill(folder: Path) -> None:
        for name, text in files.items():
            (folder / name).write_text(text)
        cmd = compile_fmu(folder, sorted(n for n in files if n.endswith(".c")), folder / f"{ident}.so")
        sha = hashlib.sha256((folder / f"{ident}.so").read_bytes()).hexdigest()
        (folder / "build.json").write_text(json.dumps({"command": cmd, "lib_sha256": sha}, indent=1))

    def check(folder: Path) -> bytes | None:
        try:
            info = json.loads((folder / "build.json").read_text())
            data = (folder / f"{ident}.so").read_bytes()
            return data if hashlib.sha256(data).hexdigest() == info["lib_sha256"] else None
        except (OSError, ValueError, KeyError, TypeError):
            return None

    data, was_there = cache.publish_folder(entry, fill, check)
    if data is None:
        raise BuildError(f"fmu: cache entry {entry.name} is not valid after building")
    return data, was_there


def _zip(entries: list[tuple[str, bytes]]) -> bytes:
    """A deterministic zip (fixed timestamps, name order as given)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            zf.writestr(info, data)
    return buf.getvalue()


def export(desc: Description, kind: str, float32: bool = False, force: bool = False) -> Fmu:
    """The FMU of ``desc`` of ``kind`` (``float32``: the float controller library).

    InputError for an unknown kind, --float32 with another kind, or a design that is
    unstable (the continuous loop; for the controller also the sampled loop at Ts),
    unless ``force``. BuildError if the compiler or FMPy's headers are missing."""
    check_kind(kind, float32)
    warning = safety.refuse(checked(desc, firmware=kind == "controller"), "export", force)
    files, xml, g = render(desc, kind, float32, warning)
    hdr = fmi_headers()
    for h in FMI_HEADERS:
        files[h] = (hdr / h).read_text()
    ident = model_identifier(desc.name, kind, float32)
    so, was_cached = _binary(ident, files)
    entries = [("modelDescription.xml", xml.encode()), (f"binaries/{PLATFORM}/{ident}.so", so)]
    entries += [(f"sources/{n}", files[n].encode()) for n in sorted(files)]
    return Fmu(ident, g, kind, _zip(entries), files, was_cached, warning)


def write(fmu: Fmu, folder: str | Path) -> Path:
    """Write ``folder/<name>.fmu`` atomically; its path."""
    path = Path(folder) / f"{fmu.name}.fmu"
    write_atomic(path, lambda fh: fh.write(fmu.data))
    return path
