"""Code generation: model + design -> C kernels (CasADi) + loop/API/main/wrapper (jinja2).

``generate(model, scenario)`` returns the files of one scenario as ``{name: text}``; it is
pure (no disk access) and deterministic, so ``make generate`` reproduces ``generated/``
byte for byte. Parameters and gains are substituted here, at generation time: the C
holds numbers, not symbols. The description that produced the code is written next to
it as ``design.json``; ``manifest.json`` lists every file's sha256 and the code hash.

Kernels (CasADi work-vector ABI, prefix = C name of the scenario):
  <p>_f_ts(x1z) -> f_ts [N]                                    (2.4)
  <p>_reference(t, p_ref) -> [x_1*(3) m, x_2*(3) m/s]          raster / zero reference
  <p>_plant(x, u) -> dx/dt                                      (2.2)
  <p>_control(t, x, p_ref) -> u [V]                             controller of the scenario
  <p>_rhs(t, x, p_ref) -> dx/dt of the closed loop              (2.2) with u = control
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import casadi as cs
import jinja2
import numpy as np
import scipy.linalg as sla

from . import __version__, firmware
from .config import ModelFile
from .design import Design, Ops, controller, design
from .errors import InputError
from .paths import TEMPLATE_DIR
from .stability import axis_blocks
from .tableaux import INTEGRATORS
from .model import axes_from_model, f_ts, initial_state, plant_vector, raster_reference, stacked_axis
from .observers import STATE_NAMES, Observer, estimates, observer_rhs

N_X = 12  # x_t(3) m, v_t(3) m/s, x_p(3) m, v_p(3) m/s
N_U = 3
N_P = 6  # run-time parameters: raster amplitude_x [m], line_period [s], line_step_y [m], u_max (3) [V]

CASADI_OPS = Ops(
    mat=lambda m: cs.sparsify(cs.DM(np.asarray(m, dtype=float))),
    vec=lambda xs: cs.DM(xs),
    vcat=lambda xs: cs.vertcat(*xs),
)


INTEGRATOR_IDS = {m.name: i for i, m in enumerate(INTEGRATORS)}
IMEX_ID = len(INTEGRATORS)  # IMEX ARS(2,2,2), written out in templates/sim.c.j2


def balanced_implicit_part(st: "Structure") -> tuple[np.ndarray, np.ndarray]:
    """(D, Ls): powers-of-two scaling and Ls = D^-1 L D of the implicit part, so the C
    can factor I - h gamma Ls without the 40 decades L spans."""
    Ls, (scale, _) = sla.matrix_balance(st.L, permute=False, separate=True)
    return scale, Ls


def _observer_state_doc(kind):
    if kind is None:
        return []
    units = {"xhat_1t": "m", "xhat_2t": "m/s", "xhat_1p": "m", "xhat_2p": "m/s"}
    return [(n, units.get(n, "m/s^2")) for n in STATE_NAMES[kind]]


def c_name(scenario: str) -> str:
    """C identifier prefix of a scenario ("combined-hgo" -> "combined_hgo")."""
    return scenario.replace("-", "_")


def _c_frac(f: Fraction) -> str:
    if f.denominator == 1:
        return f"{f.numerator}.0"
    return f"({f.numerator}.0/{f.denominator}.0)"


def law_matrix(d: Design) -> np.ndarray | None:
    """K with u = K [e; z; F_ts] for the design's law, or None when the law is not linear.

    K is the exact CasADi Jacobian of the law built from its definitions. Linearity is
    checked, not assumed: the Jacobian must not depend on its arguments and the law must
    vanish at the origin.
    """
    w = cs.SX.sym("w", 15)
    u = d.law(CASADI_OPS, w[0:6], w[6:12], w[12:15])
    K = cs.jacobian(u, w)
    if cs.depends_on(K, w) or np.any(np.array(cs.evalf(cs.substitute(u, w, cs.DM.zeros(15)))) != 0):
        return None
    return np.array(cs.evalf(K))


def collapsed_law(d: Design):
    """The design's law as the linear map it is (see :func:`law_matrix`), else the law as
    written. Every law of afmgen is linear in (e, z, F_ts): u_s, z_s and u_f are matrix
    products of them; emitting K instead of the chain of products cuts the control law's
    operations about four-fold in the generated C."""
    K = law_matrix(d)
    if K is None:
        return d.law
    Ke, Kz, KF = K[:, 0:6], K[:, 6:12], K[:, 12:15]

    def law(ops: Ops, e, z, F):
        return ops.mat(Ke) @ e + ops.mat(Kz) @ z + ops.mat(KF) @ F

    return law


@dataclass(frozen=True)
class Structure:
    """Shapes and the linear implicit part of a scenario's closed loop.

    w = [x (12); xhat (n_o)], observer components component-major like x. ``L`` is the
    (n_w x n_w) Jacobian of the loop with the input u held, at the equilibrium (the
    observers are linear in w; checked): the part the IMEX integrator treats implicitly.
    ``J`` is the closed loop's Jacobian at the equilibrium w = 0, zero reference.
    """

    n_w: int
    n_o: int
    observer: str | None
    L: np.ndarray
    J: np.ndarray


def _constant_jacobian(expr, wrt, what: str) -> np.ndarray:
    K = cs.jacobian(expr, wrt)
    if cs.depends_on(K, wrt):
        raise InputError(f"{what}: is not linear in its state, the IMEX split does not apply")
    return np.array(cs.evalf(K))


def kernels(model: ModelFile, scenario: str) -> tuple[dict[str, cs.Function], Design, Structure]:
    """CasADi Functions of a scenario, the design they embed, and the loop's structure."""
    if scenario not in model.scenarios:
        raise InputError(f"scenario: must be one of {', '.join(model.scenarios)}, got {scenario!r}")
    v = model.values
    p = c_name(scenario)
    d = design(v, model.scenarios[scenario])
    axes, tip = axes_from_model(v)
    z_b = tip.z_b
    opts = {"cse": True}
    obs_kind = model.observers[scenario]
    ob = Observer.from_model(v, obs_kind) if obs_kind else None
    n_o = 3 * ob.n if ob else 0
    n_w = N_X + n_o

    x1z = cs.SX.sym("x1z")
    fun_fts = cs.Function(f"{p}_f_ts", [x1z], [f_ts(x1z, tip, z_b)], ["x1z"], ["f_ts"], opts)

    t = cs.SX.sym("t")
    pr = cs.SX.sym("p", N_P)
    ref = cs.vertcat(*raster_reference(t, pr[0], pr[1], pr[2], cs))
    fun_ref = cs.Function(f"{p}_reference", [t, pr], [cs.densify(ref)], ["t", "p"], ["ref"], opts)

    w = cs.SX.sym("w", n_w)
    x = w[0:N_X]
    u = cs.SX.sym("u", N_U)
    F = [0, 0, f_ts(x[2], tip, z_b)]
    xdot = cs.vertcat(*plant_vector(axes, x, u, F))
    fun_plant = cs.Function(f"{p}_plant", [x, u], [cs.densify(xdot)], ["x", "u"], ["xdot"], opts)

    law = collapsed_law(d)
    if ob is None:
        u_law = controller(CASADI_OPS, d, v, lambda h: f_ts(h, tip, z_b), law=law)(x, ref)
        obs_dot = cs.SX(0, 1)
        L_o, B_u = np.zeros((0, n_w)), np.zeros((0, N_U))
    else:
        vax = stacked_axis(axes, cs.DM)
        xh = [w[N_X + 3 * j : N_X + 3 * j + 3] for j in range(ob.n)]
        e1, e2, z1, z2, f_hat = estimates(vax, ob, xh, ref[0:3], ref[3:6])  # (5.9)
        F_hat = cs.vertcat(0, 0, f_hat[2])  # F_ts = [0, 0, f_ts]: the estimate on z
        u_raw = law(CASADI_OPS, cs.vertcat(e1, e2), cs.vertcat(z1, z2), F_hat)  # (5.10)/(5.13)
        u_law = cs.fmin(cs.fmax(u_raw, -pr[3:6]), pr[3:6])  # sat, bound per axis
        f_obs = cs.vertcat(*observer_rhs(vax, ob, xh, x[0:3], x[6:9], u))  # u: the applied input
        L_o = _constant_jacobian(f_obs, w, f"observer.{obs_kind}")
        B_u = _constant_jacobian(f_obs, u, f"observer.{obs_kind}")
        obs_dot = cs.substitute(f_obs, u, u_law)
    # Implicit part of the IMEX method: the loop's Jacobian with the input held, at the
    # equilibrium (plant with f_ts'(0); observer exactly, it is linear). The input path
    # (controller gains, saturation) and the plant's nonlinear remainder stay explicit.
    plant_u = fun_plant(x, u)
    L_p = np.array(cs.evalf(cs.substitute(cs.jacobian(plant_u, w), w, cs.DM.zeros(n_w))))
    L = np.vstack([L_p, L_o])
    plant_cl = fun_plant(x, u_law)
    expl = cs.vertcat(plant_cl - cs.mtimes(cs.sparsify(cs.DM(L_p)), w), cs.mtimes(cs.sparsify(cs.DM(B_u)), u_law))
    wdot = cs.vertcat(plant_cl, obs_dot)
    # outputs densified: the C loop reads every output as a dense vector, whereas CasADi
    # writes only structural non-zeros of a sparse output
    fun_ctrl = cs.Function(f"{p}_control", [t, w, pr], [cs.densify(u_law)], ["t", "w", "p"], ["u"], opts)
    fun_rhs = cs.Function(f"{p}_rhs", [t, w, pr], [cs.densify(wdot)], ["t", "w", "p"], ["wdot"], opts)
    fun_expl = cs.Function(f"{p}_rhs_explicit", [t, w, pr], [cs.densify(expl)], ["t", "w", "p"], ["wdot"], opts)
    fns = {"f_ts": fun_fts, "reference": fun_ref, "plant": fun_plant, "control": fun_ctrl, "rhs": fun_rhs,
           "rhs_explicit": fun_expl}
    p0 = cs.DM([0.0, v["reference"]["raster"]["line_period"], 0.0, np.inf, np.inf, np.inf])
    J = np.array(cs.evalf(cs.substitute(cs.jacobian(wdot, w), cs.vertcat(t, w, pr), cs.vertcat(0, cs.DM.zeros(n_w), p0))))
    return fns, d, Structure(n_w=n_w, n_o=n_o, observer=obs_kind, L=L, J=J)


def _banner(model: ModelFile, scenario: str, comment: str = "c") -> str:
    lines = [
        f"Generated by afmgen {__version__} from model file {model.name}",
        f"(sha256 {model.sha256}) for scenario '{scenario}'. Do not edit.",
    ]
    if comment == "py":
        return "".join(f"# {l}\n" for l in lines)
    return "/* " + "\n * ".join(lines) + " */\n"


def _env() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )


def _casadi_sources(fns: dict[str, cs.Function], p: str) -> dict[str, str]:
    cg = cs.CodeGenerator(f"{p}_kernels", {"with_header": True})
    for f in fns.values():
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + "/")
        return {name: (Path(tmp) / name).read_text() for name in (f"{p}_kernels.c", f"{p}_kernels.h")}


def _jsonable(a):
    if isinstance(a, np.ndarray):
        return a.tolist()
    if isinstance(a, dict):
        return {k: _jsonable(v) for k, v in a.items()}
    if isinstance(a, (list, tuple)):
        return [_jsonable(v) for v in a]
    return a


def _law_gains(d: Design) -> dict:
    """law_gains: the map u = K_e e + K_z z + K_F F_ts that the generated C evaluates."""
    K = law_matrix(d)
    if K is None:
        return {}
    return {"law_gains": {"K_e": K[:, 0:6].tolist(), "K_z": K[:, 6:12].tolist(), "K_F": K[:, 12:15].tolist()}}


def description(model: ModelFile, scenario: str, d: Design, st: Structure) -> dict:
    """The JSON description written next to the code: everything that produced it."""
    return {
        "afmgen_version": __version__,
        "casadi_version": cs.__version__,
        "model_file": model.name,
        "model_sha256": model.sha256,
        "scenario": scenario,
        "controller": d.controller,
        "controller_notes": {**d.notes, **_law_gains(d)},
        "parameters": _jsonable(model.values),
        "design_matrices": _jsonable(d.matrices),
        "design_residuals": d.residuals,
        "integrators": [m.name for m in INTEGRATORS] + ["imex"],
        "observer": st.observer,
        "n_w": st.n_w,
        "linearisation": {"J": st.J.tolist(), "L": st.L.tolist()},
    }


def generate(model: ModelFile, scenario: str) -> dict[str, str]:
    """All files of ``generated/<scenario>/`` as ``{file name: text}`` (deterministic)."""
    p = c_name(scenario)
    fns, d, st = kernels(model, scenario)
    files = {k: _banner(model, scenario) + v for k, v in _casadi_sources(fns, p).items()}
    D, Ls = balanced_implicit_part(st)
    v = model.values
    _, tip = axes_from_model(v)
    sim = {**v["simulation"], **model.options[scenario]}  # the scenario's defaults
    ras = v["reference"]["raster"]
    sizes = {k: dict(arg=f.sz_arg(), res=f.sz_res(), iw=f.sz_iw(), w=f.sz_w()) for k, f in fns.items()}
    ctx = dict(
        p=p,
        P=p.upper(),
        scenario=scenario,
        controller=d.controller,
        banner=_banner(model, scenario),
        py_banner=_banner(model, scenario, "py"),
        n_x=N_X,
        n_w=st.n_w,
        n_o=st.n_o,
        n_u=N_U,
        n_p=N_P,
        observer=st.observer,
        obs_states=_observer_state_doc(st.observer),
        imex_id=IMEX_ID,
        D=[repr(float(x)) for x in D],
        Ls=[repr(float(x)) for x in Ls.ravel()],
        L_rows=[[(j, repr(float(c))) for j, c in enumerate(row) if c != 0] for row in st.L],
        axis_decoupled=len(axis_blocks(st.L)) == 3,
        sizes=sizes,
        max_w=max(s["w"] for s in sizes.values()),
        max_iw=max(s["iw"] for s in sizes.values()),
        max_arg=max(s["arg"] for s in sizes.values()),
        max_res=max(s["res"] for s in sizes.values()),
        integrators=[
            dict(
                name=m.name,
                id=i,
                order=m.order,
                stages=len(m.c),
                c=[_c_frac(c) for c in m.c],
                a=[[(j, _c_frac(a)) for j, a in enumerate(row) if a != 0] for row in m.a],
                b=[(j, _c_frac(b)) for j, b in enumerate(m.b) if b != 0],
            )
            for i, m in enumerate(INTEGRATORS)
        ],
        z_b=repr(float(tip.z_b)),
        x0=[repr(float(a)) for a in initial_state(v)] + ["0.0"] * st.n_o,
        dt=repr(float(sim["dt"])),
        t_end=repr(float(sim["t_end"])),
        record_every=sim["record_every"],
        default_integrator=INTEGRATOR_IDS.get(sim["integrator"], IMEX_ID),
        p_raster=[repr(float(ras["amplitude_x"])), repr(float(ras["line_period"])), repr(float(ras["line_step_y"]))],
        contact_gap=repr(float(sim["contact_gap"])),
        state_bound=repr(float(sim["state_bound"])),
    )
    env = _env()
    for tpl, out in [
        ("sim.h.j2", f"{p}_sim.h"),
        ("sim.c.j2", f"{p}_sim.c"),
        ("main.c.j2", f"main_{p}.c"),
        ("wrapper.py.j2", f"{p}_wrapper.py"),
        ("Makefile.j2", "Makefile"),
    ]:
        files[out] = env.get_template(tpl).render(**ctx)
    files.update(firmware.sources(model, scenario, _banner(model, scenario)))
    files["design.json"] = json.dumps(description(model, scenario, d, st), indent=1, sort_keys=True) + "\n"
    files["manifest.json"] = json.dumps(manifest(files), indent=1, sort_keys=True) + "\n"
    return files


def code_hash(files: dict[str, str]) -> str:
    """sha256 over every generated file except manifest.json, in name order."""
    h = hashlib.sha256()
    for name in sorted(files):
        if name == "manifest.json":
            continue
        h.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    return h.hexdigest()


def manifest(files: dict[str, str]) -> dict:
    return {
        "code_sha256": code_hash(files),
        "files": {n: hashlib.sha256(t.encode()).hexdigest() for n, t in sorted(files.items()) if n != "manifest.json"},
    }


def write_tree(files: dict[str, str], out_dir: Path) -> None:
    """Write one scenario's files to ``out_dir``: all files go to a temporary sibling
    folder first, which then replaces ``out_dir`` (the old tree is moved aside and removed
    only after the new one is in place), so a failure never leaves a partial tree."""
    import shutil  # noqa: PLC0415

    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    old = out_dir.with_name(f".{out_dir.name}.old.{tmp.name}")
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)
        for name, text in files.items():
            (tmp / name).write_text(text)
        if out_dir.exists():
            out_dir.rename(old)
        tmp.rename(out_dir)
    finally:
        if tmp.exists():
            if old.exists() and not out_dir.exists():
                old.rename(out_dir)  # put the previous tree back
            shutil.rmtree(tmp, ignore_errors=True)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
