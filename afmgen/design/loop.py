"""The closed loop of a scenario, assembled once as CasADi Functions, and its linear forms.

Input: the typed model, the scenario, its design (``afmgen.design.laws``) and observer.
Output: a :class:`Loop` holding the kernels that the code generator prints and the
loop's Jacobians (SI). Parameters and gains are numbers here: the C holds numbers, not
symbols.

Kernels (CasADi work-vector ABI, prefix = C name of the scenario):
  <p>_f_ts(x1z) -> f_ts [N]                                    (2.4)
  <p>_reference(t, p_ref) -> [x_1* (3) m, x_2* (3) m/s]        raster / zero reference
  <p>_plant(x, u) -> dx/dt                                      (2.2)
  <p>_control(t, w, p_ref) -> u [V]                             controller of the scenario (its command)
  <p>_rhs(t, w, p_ref) -> dw/dt of the closed loop              (2.2) with u = control
  <p>_rhs_explicit(t, w, p_ref) -> the part IMEX treats explicitly
  <p>_plant_amp(xa, u, u_amp) -> dxa/dt, xa = [x; u_a]          the plant behind the amplifier,
                                                                driven by a command u (sampled runs)
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from afmgen import abi, exact
from afmgen.design.laws import Design, Ops, controller, mp_ops
from afmgen.errors import InputError
from afmgen.physics.model import Axis, Tip, f_ts, f_ts_local, plant_vector, raster_reference, scan_reference, stacked_axis
from afmgen.physics.observers import Observer, estimates, observer_rhs
from afmgen.modelfile import facts
from afmgen.modelfile.types import ModelFile, Scenario

N_X = facts.N_X  # plant states: facts.PLANT_STATES, three axes each
N_U = 3
# The run-time parameter vector p is afmgen.abi.P (afmgen.abi.P_SCAN for a scan loop: the
# frame's half-size x [m], line period [s] and line step y [m] of
# afmgen.physics.model.scan_reference, the bounds, then the settling time before the frame
# [s]). The surface under the tip enters a scan loop's kernels as
# s = [h (m), dh/dx, dh/dy (1), A_H scale, R_H scale (1)] (SURFACE), read from the sample's
# grid by the C loop at every stage.
SURFACE = ("h", "h_x", "h_y", "a_A", "a_R")
SCAN_MODES = ("gap", "force")

CASADI_OPS = Ops(
    mat=lambda m: cs.sparsify(cs.DM(np.asarray(m, dtype=float))),
    vec=lambda xs: cs.DM(xs),
    vcat=lambda xs: cs.vertcat(*xs),
)


def law_matrix(d: Design) -> np.ndarray | None:
    """K with u = K [e; z; F_ts] for the design's law, or None when the law is not linear.

    Linearity is checked, not assumed, on the law's CasADi expression: its Jacobian must
    not depend on its arguments and the law must vanish at the origin. The numbers of K
    are the law evaluated exactly (mpmath, afmgen.exact) on each unit vector, rounded to
    double once: the same on every machine, and within an ulp of the Jacobian CasADi
    forms in double (tests/test_machine.py compares the two).
    """
    w = cs.SX.sym("w", 15)
    u = d.law(CASADI_OPS, w[0:6], w[6:12], w[12:15])
    K = cs.jacobian(u, w)
    if cs.depends_on(K, w) or np.any(np.array(cs.evalf(cs.substitute(u, w, cs.DM.zeros(15)))) != 0):
        return None
    mp = exact.mpmath()
    ops = mp_ops()
    cols = []
    with mp.workdps(exact.DPS):
        for j in range(15):
            unit = np.zeros(15)
            unit[j] = 1.0
            cols.append(exact.to_float(d.law(ops, ops.vec(unit[0:6]), ops.vec(unit[6:12]), ops.vec(unit[12:15]))))
    return np.hstack(cols)


def collapsed_law(d: Design, K: np.ndarray | None):
    """The design's law as the linear map K it is (``K`` from :func:`law_matrix`), else
    (K None) the law as written. The laws of afmgen are linear in (e, z, F_ts): u_s, z_s
    and u_f are matrix products of them; emitting K instead of the chain of products
    cuts the control law's operations about four-fold in the generated C."""
    if K is None:
        return d.law
    Ke, Kz, KF = K[:, 0:6], K[:, 6:12], K[:, 12:15]

    def law(ops: Ops, e, z, F):
        return ops.mat(Ke) @ e + ops.mat(Kz) @ z + ops.mat(KF) @ F

    return law


@dataclass(frozen=True)
class Loop:
    """The kernels, shapes and linear implicit part of a scenario's closed loop.

    w = [x (12); xhat (n_o); u_a (n_a); zeta (n_s)], observer components component-major
    like x, u_a the amplifier's output voltage [V] per axis when it has a bandwidth (n_a =
    3, else 0: a static amplifier is the clip of the command to its range), and zeta [m]
    the force loop's integrator of a scan in force mode (n_s = 1, else 0). ``L`` is the
    (n_w x n_w) Jacobian of the loop with the input u held, at the equilibrium (the
    observers are linear in w; checked): the part the IMEX integrator treats implicitly.
    ``J`` is the closed loop's Jacobian at the equilibrium w = 0, zero reference.
    ``functions`` maps a kernel's short name (f_ts, reference, plant, control, rhs,
    rhs_explicit) to its CasADi Function.
    """

    functions: dict
    n_w: int
    n_o: int
    n_a: int
    observer: str | None
    L: np.ndarray
    J: np.ndarray
    scan: str | None = None  # None, or the imaging mode of SCAN_MODES (kernels take the surface s)
    n_s: int = 0


def constant_jacobian(expr, wrt, at, what: str, needed_by: str) -> np.ndarray:
    """d expr / d wrt as a matrix; it must not depend on ``at`` (linearity is checked, not
    assumed), else InputError naming ``what`` and the method that ``needed_by`` it."""
    K = cs.jacobian(expr, wrt)
    if cs.depends_on(K, at):
        raise InputError(f"{what}: is not linear in its arguments, {needed_by} does not apply")
    return np.array(cs.evalf(K))


def plant_linear(axes: list[Axis], tip: Tip, force: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the plant (2.2) linearised at the equilibrium x = 0, u = 0 (SI, 12
    states), with f_ts'(0) on z, or the mechanics alone (``force`` false)."""
    x = cs.SX.sym("x", N_X)
    u = cs.SX.sym("u", N_U)
    F = [0, 0, f_ts(x[2], tip, tip.z_b) if force else 0]
    xdot = cs.vertcat(*plant_vector(axes, x, u, F))
    at = cs.vertcat(x, u)
    z = cs.DM.zeros(N_X + N_U)
    A = np.array(cs.evalf(cs.substitute(cs.jacobian(xdot, x), at, z)))
    B = np.array(cs.evalf(cs.substitute(cs.jacobian(xdot, u), at, z)))
    return A, B


def amplifier(model: ModelFile, u_cmd, u_a, u_max):
    """The amplifier between the controller's command ``u_cmd`` and the piezotube
    (docs/amplifier.md): (voltage applied to the plant [V], du_a/dt [V/s] or an empty
    vector). Static (no bandwidth): the command clipped to +-u_max. With a bandwidth f_c
    [Hz]: a first-order lag du_a/dt = 2 pi f_c (clip(u_cmd) - u_a), its rate clipped to
    +-slew_rate [V/s] when one is given; the plant sees u_a."""
    amp = model.amplifier
    u_in = cs.fmin(cs.fmax(u_cmd, -u_max), u_max)
    if not amp.dynamic:
        return u_in, cs.SX(0, 1)
    rate = cs.vertcat(*(2 * np.pi * amp.bandwidth[i] * (u_in[i] - u_a[i]) for i in range(N_U)))
    if amp.slew_rate is not None:
        s = cs.DM(amp.slew_rate)
        rate = cs.fmin(cs.fmax(rate, -s), s)
    return u_a, rate


@dataclass(frozen=True)
class _Symbols:
    """The symbols of one loop's kernels: time t, state w (its plant part x), input u, run-time
    parameters pr (laid out as ``lay``), the surface s of a scan loop (else None), the
    stacked axes, the observer's state blocks, and the physical force at a tip height."""

    t: object
    w: object
    x: object
    u: object
    pr: object
    lay: object
    surf: object
    vax: Axis
    xh: list
    force: object
    n_w: int


def _reference(s: _Symbols, scan: str | None, name: str, opts: dict):
    """The lateral (raster, or the frame's) reference and its kernel <p>_reference."""
    if scan:
        lat = scan_reference(s.t, s.pr[0], s.pr[1], s.pr[2], s.pr[s.lay.offset("settle")], cs)
        ref_lat = cs.vertcat(lat[0], lat[1], 0, lat[2], lat[3], 0)
    else:
        ref_lat = cs.vertcat(*raster_reference(s.t, s.pr[0], s.pr[1], s.pr[2], cs))
    return ref_lat, cs.Function(name, [s.t, s.pr], [cs.densify(ref_lat)], ["t", "p"], ["ref"], opts)


def _loop_reference(model: ModelFile, scan: str | None, ob: Observer | None, s: _Symbols, ref_lat):
    """(reference [x_1*, x_2*], d zeta/dt) of the loop: the lateral reference, and on z the
    surface under the tip ("gap") or the force loop's output ("force", PI on the measured or
    estimated force)."""
    x, surf = s.x, s.surf
    if scan == "gap":  # the surface under the tip, moving with the tip: d/dt h = grad h . v_t
        return cs.vertcat(ref_lat[0], ref_lat[1], surf[0], ref_lat[3], ref_lat[4], surf[1] * x[3] + surf[2] * x[4]), cs.SX(0, 1)
    if scan == "force":
        sec = model.scan
        f_meas = estimates(s.vax, ob, s.xh, ref_lat[0:3], ref_lat[3:6])[4][2] if ob else s.force(x[2])
        lim = sec.force_error_limit  # N: the observers' peaking must not wind the loop up
        e_f = cs.fmin(cs.fmax(f_meas - sec.force_setpoint, -lim), lim)  # positive: too repulsive, the tip is to rise
        zeta = s.w[s.n_w - 1]
        return cs.vertcat(ref_lat[0], ref_lat[1], zeta + sec.k_p * e_f, ref_lat[3], ref_lat[4], sec.k_i * e_f), sec.k_i * e_f
    return ref_lat, cs.SX(0, 1)


def _law(d: Design, ob: Observer | None, kind: str | None, axes: list[Axis], tip: Tip, law, s: _Symbols, ref):
    """(u_law, d xhat/dt, L_o, B_u): the command, and for output feedback the observer's
    right-hand side with its constant Jacobians (the IMEX split's implicit part)."""
    if ob is None:
        u_law = controller(CASADI_OPS, d, axes, lambda h: f_ts(h, tip, tip.z_b), law=law)(s.x, ref)
        return u_law, cs.SX(0, 1), np.zeros((0, s.n_w)), np.zeros((0, N_U))
    e1, e2, z1, z2, f_hat = estimates(s.vax, ob, s.xh, ref[0:3], ref[3:6])  # (5.9)
    F_hat = cs.vertcat(0, 0, f_hat[2])  # F_ts = [0, 0, f_ts]: the estimate on z
    u_raw = law(CASADI_OPS, cs.vertcat(e1, e2), cs.vertcat(z1, z2), F_hat)  # (5.10)/(5.13)
    u_law = cs.fmin(cs.fmax(u_raw, -s.pr[s.lay.slice("u_max")]), s.pr[s.lay.slice("u_max")])  # sat, bound per axis
    f_obs = cs.vertcat(*observer_rhs(s.vax, ob, s.xh, s.x[0:3], s.x[6:9], s.u))  # u: the applied input
    L_o = constant_jacobian(f_obs, s.w, s.w, f"observer.{kind}", "the IMEX split")
    B_u = constant_jacobian(f_obs, s.u, s.w, f"observer.{kind}", "the IMEX split")
    return u_law, cs.substitute(f_obs, s.u, u_law), L_o, B_u  # the observer knows the command, not the amplifier's output


def _plant_amp(model: ModelFile, axes: list[Axis], tip: Tip, u, name: str, opts: dict):
    """The kernel <p>_plant_amp: the plant behind the amplifier, for the sampled-data run
    (the firmware's command held)."""
    n_a = N_U if model.amplifier.dynamic else 0
    xa = cs.SX.sym("xa", N_X + n_a)
    ua = cs.SX.sym("u_amp", N_U)
    u_pa, amp_pa = amplifier(model, u, xa[N_X:], ua)
    xa_dot = cs.vertcat(cs.vertcat(*plant_vector(axes, xa[0:N_X], u_pa, [0, 0, f_ts(xa[2], tip, tip.z_b)])), amp_pa)
    return cs.Function(name, [xa, u, ua], [cs.densify(xa_dot)], ["xa", "u", "u_amp"], ["xadot"], opts)


def _jacobian(model: ModelFile, s: _Symbols, wdot, scan: str | None) -> np.ndarray:
    """J: the closed loop's Jacobian at the equilibrium w = 0, zero reference (a scan loop: the
    flat, uniform sample of the thesis)."""
    p0 = abi.p_vector([0.0, model.raster.line_period, 0.0], np.inf, model.amplifier.u_max, 0.0 if scan else None).tolist()
    at, val = cs.vertcat(s.t, s.w, s.pr), cs.vertcat(0, cs.DM.zeros(s.n_w), cs.DM(p0))
    if scan:
        at, val = cs.vertcat(at, s.surf), cs.vertcat(val, cs.DM([0.0, 0.0, 0.0, 1.0, 1.0]))
    return np.array(cs.evalf(cs.substitute(cs.jacobian(wdot, s.w), at, val)))


def assemble(model: ModelFile, sc: Scenario, d: Design, ob: Observer | None, axes: list[Axis], tip: Tip,
             law, scan: str | None = None) -> Loop:
    """The CasADi kernels of scenario ``sc`` with control law ``law`` (the collapsed form
    of ``d``'s law, see :func:`collapsed_law`) and the loop's Jacobians.

    ``scan`` ("gap" or "force") builds the imaging loop instead (docs/imaging.md): the
    force is (2.4) at the local gap with the local Hamaker constants of the surface s, the
    lateral reference is the frame's raster, and the z reference is the surface height
    under the tip ("gap": an ideal gap sensor) or the output of a PI loop on the measured
    (state feedback) or estimated (output feedback) force ("force", gains in [scan])."""
    p = sc.c_name
    z_b = tip.z_b
    opts = {"cse": True}
    n_o = 3 * ob.n if ob else 0
    n_a = N_U if model.amplifier.dynamic else 0
    n_s = 1 if scan == "force" else 0
    n_w = N_X + n_o + n_a + n_s
    lay = abi.p_layout(bool(scan))

    surf = cs.SX.sym("s", len(SURFACE)) if scan else None
    extra, extra_names = ([surf], ["s"]) if scan else ([], [])  # the kernels' extra input

    def force(z):  # the physical force at tip height z above z_b
        return f_ts_local(z, tip, z_b, surf[0], surf[3], surf[4]) if scan else f_ts(z, tip, z_b)

    x1z = cs.SX.sym("x1z")
    fun_fts = cs.Function(f"{p}_f_ts", [x1z, *extra], [force(x1z)], ["x1z", *extra_names], ["f_ts"], opts)
    t, pr = cs.SX.sym("t"), cs.SX.sym("p", lay.size)
    w = cs.SX.sym("w", n_w)
    s = _Symbols(t, w, w[0:N_X], cs.SX.sym("u", N_U), pr, lay, surf, stacked_axis(axes, cs.DM),
                 [w[N_X + 3 * j : N_X + 3 * j + 3] for j in range(ob.n)] if ob else [], force, n_w)
    ref_lat, fun_ref = _reference(s, scan, f"{p}_reference", opts)
    x, u = s.x, s.u
    xdot = cs.vertcat(*plant_vector(axes, x, u, [0, 0, f_ts(x[2], tip, z_b)]))
    fun_plant = cs.Function(f"{p}_plant", [x, u], [cs.densify(xdot)], ["x", "u"], ["xdot"], opts)
    ref, zeta_dot = _loop_reference(model, scan, ob, s, ref_lat)
    u_law, obs_dot, L_o, B_u = _law(d, ob, sc.observer, axes, tip, law, s, ref)
    u_plant, amp_dot = amplifier(model, u_law, w[N_X + n_o : N_X + n_o + n_a], pr[lay.slice("u_amp")])
    # Implicit part of the IMEX method: the loop's Jacobian with the input held, at the
    # equilibrium (plant with f_ts'(0); observer exactly, it is linear). The input path
    # (controller gains, saturation, amplifier) and the plant's nonlinear remainder stay explicit.
    L_p = np.hstack([plant_linear(axes, tip)[0], np.zeros((N_X, n_o + n_a + n_s))])
    L = np.vstack([L_p, L_o, np.zeros((n_a + n_s, n_w))])
    plant_cl = cs.vertcat(*plant_vector(axes, x, u_plant, [0, 0, force(x[2])])) if scan else fun_plant(x, u_plant)
    expl = cs.vertcat(plant_cl - cs.mtimes(cs.sparsify(cs.DM(L_p)), w), cs.mtimes(cs.sparsify(cs.DM(B_u)), u_law),
                      amp_dot, zeta_dot)
    wdot = cs.vertcat(plant_cl, obs_dot, amp_dot, zeta_dot)
    # outputs densified: the C loop reads every output as a dense vector, whereas CasADi
    # writes only structural non-zeros of a sparse output
    args, names = [t, w, pr, *extra], ["t", "w", "p", *extra_names]
    fns = {"f_ts": fun_fts, "reference": fun_ref, "plant": fun_plant,
           "control": cs.Function(f"{p}_control", args, [cs.densify(u_law)], names, ["u"], opts),
           "rhs": cs.Function(f"{p}_rhs", args, [cs.densify(wdot)], names, ["wdot"], opts),
           "rhs_explicit": cs.Function(f"{p}_rhs_explicit", args, [cs.densify(expl)], names, ["wdot"], opts),
           "plant_amp": _plant_amp(model, axes, tip, u, f"{p}_plant_amp", opts)}
    return Loop(functions=fns, n_w=n_w, n_o=n_o, n_a=n_a, observer=sc.observer, L=L, J=_jacobian(model, s, wdot, scan),
                scan=scan, n_s=n_s)
