"""Sampled-data design: the scenario's controller as one step of period Ts (the firmware
controller library), the stability of the sampled closed loop, and the firmware's
constants in internal units. The C printing is ``afmgen.codegen.ctrl``.

Everything the firmware step computes is a linear map plus, for state feedback, the
tip-sample force (2.4):

  state feedback (linear, nonlinear, pd): y = the measured plant state x (12),
      u = K_y y + K_r ref + k_F f_ts(y_z - ref_z)          (3.26) / (4.18) / (4.21)
  output feedback (combined-hgo, cascaded-ehgo): y = the thesis' measurements,
      xhat' = A_o xhat + B_y y + B_u u                      (5.8) / (5.12), linear (checked)
      u = sat(K_xhat xhat + K_r ref)                        (5.9)-(5.10) / (5.13)

The maps are exact CasADi Jacobians of the laws in ``afmgen.design`` and
``afmgen.observers``; linearity is checked, not assumed. The observer is advanced over
one sample period Ts by its exact discretisation: u held over the period (zero-order
hold, as the DAC applies it) and y linear between the last two samples (first-order
hold), so  xhat_k = Phi xhat_{k-1} + G_u u_{k-1} + G_0 y_{k-1} + G_1 (y_k - y_{k-1}),
with Phi = exp(A_o Ts) and the G from one matrix exponential of the augmented system,
computed per axis in 50-digit arithmetic (A_o spans ~30 decades).

The C holds every constant in internal units nm, us, nN, V (see UNITS): SI values
enter and leave at the API, converted there, so that the float build's constants and
signals stay far inside float range (in SI, R_H = 1.36e-70 J m^6 is below it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol

import casadi as cs
import mpmath as mp
import numpy as np
import scipy.linalg as sla

from afmgen import exact
from afmgen.design.laws import controller, cost_weights, fts_slope
from afmgen.design.loop import CASADI_OPS, constant_jacobian
from afmgen.design.loop import plant_linear as loop_plant_linear
from afmgen.design.stability import largest_stable
from afmgen.errors import InputError
from afmgen.physics.model import stacked_axis
from afmgen.physics.observers import STATE_NAMES, estimates, observer_rhs
from afmgen.modelfile import facts

# The 1 MHz firmware option (docs/firmware.md): the discrete-time LQR at Ts = 1e-6 s and,
# for the combined observer, eps_h = 1000 * 1e-10 = 1e-7; model-file changes for
# afmgen.modelfile.with_changes.
ONE_MEGAHERTZ = {("firmware", "Ts"): 1e-6, ("firmware", "law"): "dlqr", ("firmware", "eps_h_scale"): 1000.0}


class Described(Protocol):
    """What the sampled-data design reads of a scenario's description
    (:class:`afmgen.design.description.Description` has it; the description module
    imports this one, not the other way round)."""

    model: Any
    scenario: Any
    axes: tuple
    tip: Any
    design: Any
    law: Callable[..., Any]
    observer: Any
    firmware: Any

_DPS = 50

# Internal unit of each SI unit (SI value = internal value * scale).
UNITS = {
    "m": ("nm", 1e-9),
    "m/s": ("nm/us", 1e-3),
    "m/s^2": ("nm/us^2", 1e3),
    "N": ("nN", 1e-9),
    "V": ("V", 1.0),
}
PLANT_UNITS = list(facts.PLANT_UNITS)
REF_UNITS = list(facts.REFERENCE_UNITS)


@dataclass(frozen=True)
class Maps:
    """The linear maps of one scenario's firmware controller (SI).

    ``y_index``: the plant state entries measured (indices into x = [x_t, v_t, x_p, v_p]);
    ``K_y`` (3 x n_y), ``K_r`` (3 x 6), ``k_F`` (3,) for state feedback; for output
    feedback ``A_o`` (n_o x n_o), ``B_y`` (n_o x n_y), ``B_u`` (n_o x 3), ``K_x`` (3 x n_o),
    ``K_r``, and ``xhat_units``.
    """

    y_index: list[int]
    K_r: np.ndarray
    K_y: np.ndarray | None = None
    k_F: np.ndarray | None = None
    A_o: np.ndarray | None = None
    B_y: np.ndarray | None = None
    B_u: np.ndarray | None = None
    K_x: np.ndarray | None = None
    xhat_units: tuple[str, ...] = ()

    @property
    def observer(self) -> bool:
        return self.A_o is not None

    @property
    def y_units(self) -> list[str]:
        return [PLANT_UNITS[i] for i in self.y_index]


def _jac(expr, wrt, at, what: str) -> np.ndarray:
    return constant_jacobian(expr, wrt, at, what, "the firmware step")


def _measured(kind: str | None) -> list[int]:
    """Measured plant entries: state feedback all 12; combined x_1t, x_1p; cascaded x_1p."""
    if kind is None:
        return list(range(12))
    return [0, 1, 2, 6, 7, 8] if kind == "combined" else [6, 7, 8]


def maps(desc: Described) -> Maps:
    """The firmware controller's linear maps of a scenario (SI): exact CasADi Jacobians
    of its law (the thesis' collapsed law, or the "dlqr" law) and of its observer."""
    model, d, axes = desc.model, desc.design, desc.axes
    law = desc.law if model.firmware.law == "thesis" else sampled_law(desc)
    kind = desc.scenario.observer
    scenario = desc.scenario.name
    ref = cs.SX.sym("ref", 6)
    if kind is None:
        x = cs.SX.sym("x", 12)
        F = cs.SX.sym("F")
        u = controller(CASADI_OPS, d, axes, lambda h: F, law=law)(x, ref)
        args = cs.vertcat(x, ref, F)
        if np.any(np.array(cs.evalf(cs.substitute(u, args, cs.DM.zeros(19)))) != 0):
            raise InputError(f"scenario.{scenario}: the law is not linear, the firmware step does not apply")
        return Maps(_measured(None), _jac(u, ref, args, scenario), K_y=_jac(u, x, args, scenario),
                    k_F=_jac(u, F, args, scenario).ravel())
    ob = replace(desc.observer, eps_h=desc.observer.eps_h * model.firmware.eps_h_scale)  # 1 = the thesis' eps_h
    idx = _measured(kind)
    n_o = 3 * ob.n
    xh = cs.SX.sym("xhat", n_o)
    y = cs.SX.sym("y", len(idx))
    u = cs.SX.sym("u", 3)
    vax = stacked_axis(axes, cs.DM)
    parts = [xh[3 * j : 3 * j + 3] for j in range(ob.n)]
    y_t, y_p = (y[0:3], y[3:6]) if kind == "combined" else (cs.DM.zeros(3), y[0:3])
    f_obs = cs.vertcat(*observer_rhs(vax, ob, parts, y_t, y_p, u))  # (5.8) / (5.12)
    e1, e2, z1, z2, f_hat = estimates(vax, ob, parts, ref[0:3], ref[3:6])  # (5.9)
    u_law = law(CASADI_OPS, cs.vertcat(e1, e2), cs.vertcat(z1, z2), cs.vertcat(0, 0, f_hat[2]))  # (5.10)/(5.13)
    args = cs.vertcat(xh, y, u, ref)
    zero = cs.DM.zeros(args.shape[0])
    for what, e in (("observer", f_obs), ("law", u_law)):
        if np.any(np.array(cs.evalf(cs.substitute(e, args, zero))) != 0):
            raise InputError(f"observer.{kind}: the {what} is not linear, the firmware step does not apply")
    w = f"observer.{kind}"
    return Maps(idx, _jac(u_law, ref, args, w), A_o=_jac(f_obs, xh, args, w), B_y=_jac(f_obs, y, args, w),
                B_u=_jac(f_obs, u, args, w), K_x=_jac(u_law, xh, args, w),
                xhat_units=tuple(facts.observer_unit(n) for n in STATE_NAMES[kind] for _ in range(3)))


def sampled_law(desc: Described):
    """``[firmware] law = "dlqr"``: the law u = K_e e + K_z z of the discrete-time LQR of
    the plant's mechanics (2.2) (F_ts = 0), sampled with a zero-order hold at Ts, for the
    cost weights (4.19) on e and z (2.11) of the controller section named by
    ``[firmware] dlqr_weights``: the sampled counterpart of the
    thesis' continuous design, not a formula of the thesis. Like the PD tuning
    (design.pd_design) it leaves the force out: designed on f_ts'(0) = 5.7 N/m it leans on
    a spring the real force does not provide 3 nm away, and z diverges from Table 3.2.
    Solved per axis in the internal units; the Riccati residual is checked."""
    Ts = desc.scenario.Ts
    axes = desc.axes
    A, B = plant_linear(desc, force=False)
    q, R_all = cost_weights(desc.model, desc.model.firmware.dlqr_weights)
    r = np.diag(R_all)
    Ke, Kz = np.zeros((3, 6)), np.zeros((3, 6))
    with mp.workdps(_DPS):
        S = mp.diag([mp.mpf(UNITS[u][1]) for u in ("m", "m/s", "m", "m/s")])
        iS = mp.diag([1 / mp.mpf(UNITS[u][1]) for u in ("m", "m/s", "m", "m/s")])
        for a, ax in enumerate(axes):
            ix = axis_index(12, a)
            k_t, eps = ax.k_t, ax.eps
            T = exact.to_mp(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [-k_t, 0, k_t, 0], [0, -eps * k_t, 0, eps * k_t]]))  # x -> (e, z)
            M = np.zeros((5, 5))
            M[:4, :4], M[:4, 4] = A[np.ix_(ix, ix)], B[ix, a]
            E = _expm_top(M, Ts, 5)
            Ad, Bd = iS * E[0:4, 0:4] * S, iS * E[0:4, 4:5]
            Q, R = S * T.T * mp.diag([mp.mpf(v) for v in q]) * T * S, mp.matrix([[mp.mpf(float(r[a]))]])
            K = _dlqr_mp(Ad, Bd, Q, R)
            if K is None:
                raise InputError(f"firmware.law: the discrete-time LQR at Ts = {Ts:g} s has no stabilising solution on axis {'xyz'[a]}")
            K_ez = exact.to_float(K * iS * exact.inverse(T))  # V per (e_1 m, e_2 m/s, z_1 N, z_2 N/s)
            Ke[a, a], Ke[a, 3 + a], Kz[a, a], Kz[a, 3 + a] = K_ez[0]

    def law(ops, e, z, F):
        return ops.mat(Ke) @ e + ops.mat(Kz) @ z

    return law


def _dlqr_mp(Ad, Bd, Q, R, steps: int = 40):
    """The gain K of u = K x of the discrete-time LQR (x_{k+1} = Ad x_k + Bd u_k, cost
    sum x'Qx + u'Ru) in mpmath, or None when there is no stabilising solution.

    scipy's solution of the Riccati equation (in double) is only the start of Hewer's
    iteration: each step solves the discrete Lyapunov equation of the closed loop exactly
    (Kronecker form) and updates K; it converges to the exact solution whatever the start,
    so K does not depend on the LAPACK that found the start (an iteration that does not
    converge is refused: its digits would). The residual of the Riccati equation and the
    closed loop's spectral radius are checked in mpmath."""
    with mp.workdps(_DPS):
        n = Ad.rows
        try:
            P0 = sla.solve_discrete_are(*(exact.to_float(m) for m in (Ad, Bd, Q, R)))
        except (np.linalg.LinAlgError, ValueError):
            return None
        if not np.all(np.isfinite(P0)):
            return None
        P = exact.to_mp((P0 + P0.T) / 2)

        def gain(P):
            return -exact.solve(R + Bd.T * P * Bd, Bd.T * P * Ad)

        K, converged = gain(P), False
        for _ in range(steps):
            Acl = Ad + Bd * K
            C = Q + K.T * R * K
            M = mp.eye(n * n)  # (I - Acl' (x) Acl') vec P = vec C, row-major vec
            for i in range(n):
                for j in range(n):
                    for k in range(n):
                        for l in range(n):
                            M[i * n + j, k * n + l] -= Acl[k, i] * Acl[l, j]
            try:
                x = mp.lu_solve(M, mp.matrix([C[i, j] for i in range(n) for j in range(n)]))
            except ZeroDivisionError:
                return None
            P_new = mp.matrix(n, n)
            for i in range(n):
                for j in range(n):
                    P_new[i, j] = (x[i * n + j] + x[j * n + i]) / 2
            delta = mp.mnorm(P_new - P, 1) / mp.mnorm(P_new, 1)
            P, K = P_new, gain(P_new)
            if delta < mp.mpf(10) ** (-30):
                converged = True
                break
        if not converged:
            raise InputError(f"firmware.law: the discrete-time LQR did not converge in {steps} steps "
                             f"(last relative change {float(delta):.1e}); the dlqr weights or Ts are too badly scaled")
        G = R + Bd.T * P * Bd
        res = Ad.T * P * Ad - P - Ad.T * P * Bd * exact.solve(G, Bd.T * P * Ad) + Q
        radius = max(abs(e) for e in mp.eig(Ad + Bd * K, left=False, right=False))
        if not mp.mnorm(res, "f") <= mp.mpf("1e-8") * mp.mnorm(P, "f") or radius >= 1:
            return None
        return K


# ---------------------------------------------------------------------------------------
# exact discretisation, per axis in extended precision


def axis_index(n: int, a: int) -> list[int]:
    """Entries of axis a in a component-major vector of n entries (x, y, z interleaved)."""
    return list(range(a, n, 3))


def _expm_top(M: np.ndarray, Ts: float, n: int) -> mp.matrix:
    """First n rows of exp(M Ts) as an mpmath matrix (call inside mp.workdps(_DPS))."""
    E = mp.expm(mp.matrix(M.tolist()) * mp.mpf(Ts))
    return E[0:n, 0 : M.shape[1]]


@dataclass(frozen=True)
class Discrete:
    """xhat_k = Phi xhat_{k-1} + G_u u_{k-1} + G_0 y_{k-1} + G_1 (y_k - y_{k-1}) (SI)."""

    Phi: np.ndarray
    G_u: np.ndarray
    G_0: np.ndarray
    G_1: np.ndarray


def _check_decoupled(fm: Maps) -> None:
    n_o, n_y = fm.A_o.shape[0], fm.B_y.shape[1]
    for a in range(3):
        io = axis_index(n_o, a)
        other = [i for i in range(n_o) if i not in io]
        if (np.any(fm.A_o[np.ix_(io, other)] != 0) or np.any(np.delete(fm.B_u[io], a, axis=1) != 0)
                or np.any(fm.B_y[np.ix_(io, [j for j in range(n_y) if j not in axis_index(n_y, a)])] != 0)):
            raise InputError("observer: the axes are coupled, the per-axis discretisation does not apply")


def discretise_axis(fm: Maps, Ts: float, a: int) -> dict[str, mp.matrix]:
    """Phi, G_u, G_0, G_1 of axis a (mpmath, _DPS digits): the top block row of
    exp([[A, B_u, B_y, 0], [0, 0, 0, 0], [0, 0, 0, I/Ts], [0, 0, 0, 0]] Ts)."""
    n_o, n_y = fm.A_o.shape[0], fm.B_y.shape[1]
    io, iy = axis_index(n_o, a), axis_index(n_y, a)
    no, ny = len(io), len(iy)
    M = np.zeros((no + 1 + 2 * ny, no + 1 + 2 * ny))
    M[:no, :no] = fm.A_o[np.ix_(io, io)]
    M[:no, no] = fm.B_u[io, a]
    M[:no, no + 1 : no + 1 + ny] = fm.B_y[np.ix_(io, iy)]
    M[no + 1 : no + 1 + ny, no + 1 + ny :] = np.eye(ny) / Ts
    with mp.workdps(_DPS):
        E = _expm_top(M, Ts, no)
        return {"Phi": E[:, 0:no], "G_u": E[:, no : no + 1], "G_0": E[:, no + 1 : no + 1 + ny],
                "G_1": E[:, no + 1 + ny : no + 1 + 2 * ny]}


def discretise(fm: Maps, Ts: float) -> Discrete:
    """Exact discretisation of the observer over Ts (u zero-order hold, y first-order
    hold), assembled from the per-axis blocks (the axes are decoupled: checked)."""
    _check_decoupled(fm)
    n_o, n_y = fm.A_o.shape[0], fm.B_y.shape[1]
    out = {k: np.zeros(s) for k, s in (("Phi", (n_o, n_o)), ("G_u", (n_o, 3)), ("G_0", (n_o, n_y)), ("G_1", (n_o, n_y)))}
    for a in range(3):
        io, iy = axis_index(n_o, a), axis_index(n_y, a)
        blk = discretise_axis(fm, Ts, a)
        cols = {"Phi": io, "G_u": [a], "G_0": iy, "G_1": iy}
        for k, c in cols.items():
            out[k][np.ix_(io, c)] = np.array(blk[k].tolist(), dtype=float)
    return Discrete(**out)


# ---------------------------------------------------------------------------------------
# the sampled closed loop, linearised at the equilibrium


def plant_linear(desc: Described, force: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the scenario's plant (2.2) at the equilibrium (``afmgen.design.loop``)."""
    return loop_plant_linear(list(desc.axes), desc.tip, force)


def _rounded(M: mp.matrix, dtype) -> mp.matrix:
    """M with every entry rounded to ``dtype`` (None: unchanged)."""
    if dtype is None:
        return M
    return mp.matrix([[mp.mpf(float(dtype(float(M[i, j])))) for j in range(M.cols)] for i in range(M.rows)])


def sampled_loop(desc: Described, Ts: float, dtype=None, amplifier: bool = True, force: bool = True) -> list[mp.matrix]:
    """One-sample maps of the linearised sampled loop, one per axis (mpmath matrices).

    State feedback: x_{k+1} = (A_d + B_d K) x_k. Output feedback, with
    s_k = [x_k, xhat_{k-1}, u_{k-1}, y_{k-1}]: y_k = C x_k, xhat_k from the discretised
    observer, u_k = K_x xhat_k (saturation inactive), x_{k+1} = A_d x_k + B_d u_k.
    The plant is discretised exactly with u held (zero-order hold). With an amplifier
    bandwidth f_c (docs/amplifier.md) the plant's state on each axis gains the amplifier's
    output u_a, du_a/dt = 2 pi f_c (u - u_a), and the piezo sees u_a: the DAC holds the
    command, the lag acts inside the period (``amplifier`` false leaves it out, to tell
    what it costs). ``force`` false leaves out the tip force's slope f_ts'(0). ``dtype``
    (np.float64, np.float32) rounds the observer coefficients as the C holds them.
    """
    fm = desc.firmware.maps
    A, B = plant_linear(desc, force)
    k_f = fts_slope(desc.tip)
    amp = desc.model.amplifier
    lag = amplifier and amp.dynamic
    nx = 5 if lag else 4  # the plant's states per axis (x_t, v_t, x_p, v_p[, u_a])
    out = []
    with mp.workdps(_DPS):
        for a in range(3):
            ix = axis_index(12, a)
            Mp = np.zeros((nx + 1, nx + 1))
            Mp[:4, :4] = A[np.ix_(ix, ix)]
            Mp[:4, 4] = B[ix, a]  # the piezo's voltage: u_a behind a lag, else the held command
            if lag:
                w_a = 2 * np.pi * amp.bandwidth[a]
                Mp[4, 4], Mp[4, 5] = -w_a, w_a
            E = _expm_top(Mp, Ts, nx)
            Ad, Bd = E[:, 0:nx], E[:, nx : nx + 1]
            if not fm.observer:
                K = np.zeros(nx)
                K[:4] = fm.K_y[a, ix]
                if a == 2 and force:
                    K[0] += fm.k_F[2] * k_f  # f_ts linearised: d f_ts / d x_tz at 0
                out.append(Ad + Bd * mp.matrix([K.tolist()]))
                continue
            n_o, n_y = fm.A_o.shape[0], len(fm.y_index)
            io, iy = axis_index(n_o, a), axis_index(n_y, a)
            no, ny = len(io), len(iy)
            C = mp.zeros(ny, nx)
            for r, j in enumerate(iy):
                C[r, ix.index(fm.y_index[j])] = 1
            blk = {k: _rounded(v, dtype) for k, v in discretise_axis(fm, Ts, a).items()}
            Kx = mp.matrix([fm.K_x[a, io].tolist()])
            n = nx + no + 1 + ny
            # s_k -> xhat_k = G_1 C x + Phi xhat + G_u u_prev + (G_0 - G_1) y_prev
            X = mp.zeros(no, n)
            blocks_ = [(0, blk["G_1"] * C), (nx, blk["Phi"]), (nx + no, blk["G_u"]), (nx + no + 1, blk["G_0"] - blk["G_1"])]
            for c0, Bk in blocks_:
                for i in range(no):
                    for j in range(Bk.cols):
                        X[i, c0 + j] = Bk[i, j]
            U = Kx * X
            AdS = mp.zeros(nx, n)
            for i in range(nx):
                for j in range(nx):
                    AdS[i, j] = Ad[i, j]
            Xnext = AdS + Bd * U
            M = mp.zeros(n, n)
            for j in range(n):
                for i in range(nx):
                    M[i, j] = Xnext[i, j]
                for i in range(no):
                    M[nx + i, j] = X[i, j]
                M[nx + no, j] = U[0, j]
            for r in range(ny):
                for j in range(nx):
                    M[nx + no + 1 + r, j] = C[r, j]
            out.append(M)
    return out


def spectral_radius(desc: Described, Ts: float, dtype=None, amplifier: bool = True, force: bool = True) -> float:
    """Largest |eigenvalue| of the linearised sampled loop at sample period Ts [s]
    (``amplifier``, ``force``: as for :func:`sampled_loop`)."""
    return dominant_mode(desc, Ts, dtype, amplifier, force)[2]


def dominant_mode(desc: Described, Ts: float, dtype=None, amplifier: bool = True,
                  force: bool = True) -> tuple[list[int], complex, float]:
    """(the axes whose largest |eigenvalue| is the loop's, to 1e-12; that eigenvalue; its
    modulus) of the linearised sampled loop (the modulus rounded once from 50 digits)."""
    loops = sampled_loop(desc, Ts, dtype, amplifier, force)
    with mp.workdps(_DPS):
        tops = []
        for M in loops:
            ev = mp.eig(M, left=False, right=False)
            tops.append(max(ev, key=abs))
        size = max(abs(e) for e in tops)
        axes = [a for a, e in enumerate(tops) if abs(e) >= size * (1 - mp.mpf("1e-12"))]
        return axes, complex(tops[axes[0]]), float(size)


def largest_stable_Ts(desc: Described, Ts_min: float = 1e-11, Ts_max: float = 1e-5) -> float:
    """Largest Ts such that the sampled loop is stable on a log grid from Ts_min up to
    it, refined by bisection to 1e-2 relative; 0 if Ts_min is already unstable."""
    return largest_stable(lambda h: spectral_radius(desc, h) < 1.0, Ts_min, Ts_max, rel=1.01, n_grid=13)


# ---------------------------------------------------------------------------------------
# C sources


def _scale(units) -> np.ndarray:
    return np.array([UNITS[u][1] for u in units])


@dataclass(frozen=True)
class Internal:
    """The firmware's constants in internal units (nm, us, nN, V): the maps of
    :class:`Maps`, scaled as M_int = diag(1/S_out) M diag(S_in), and the force (2.4)."""

    y_scale: np.ndarray
    ref_scale: np.ndarray
    xhat_scale: np.ndarray
    law: np.ndarray  # rows of u over [y | ref | f_ts] (state feedback) or [xhat | ref]
    obs: np.ndarray | None  # rows of xhat_k over [xhat | u_prev | y_prev | dy]
    z_b: float
    c8: float
    c2: float


def internal(fm: Maps, desc: Described, Ts: float) -> Internal:
    """The firmware's constants at sample period Ts [s] in internal units."""
    tip = desc.tip
    sy, sr = _scale(fm.y_units), _scale(REF_UNITS)
    s_m, s_f = UNITS["m"][1], UNITS["N"][1]
    with mp.workdps(_DPS):  # exact, rounded once (libm's pow differs between platforms)
        c8 = float(mp.mpf(tip.R_H) * mp.mpf(tip.r_t) / 180 / (mp.mpf(s_f) * mp.mpf(s_m) ** 8))  # (2.4): N m^8 -> nN nm^8
        c2 = float(mp.mpf(tip.A_H) * mp.mpf(tip.r_t) / 6 / (mp.mpf(s_f) * mp.mpf(s_m) ** 2))  # N m^2 -> nN nm^2
    if not fm.observer:
        law = np.hstack([fm.K_y * sy, fm.K_r * sr, fm.k_F[:, None] * s_f])
        return Internal(sy, sr, np.zeros(0), law, None, tip.z_b / s_m, c8, c2)
    sx = _scale(fm.xhat_units)
    d = discretise(fm, Ts)
    obs = np.hstack([d.Phi * sx, d.G_u * 1.0, d.G_0 * sy, d.G_1 * sy]) / sx[:, None]
    law = np.hstack([fm.K_x * sx, fm.K_r * sr])
    return Internal(sy, sr, sx, law, obs, tip.z_b / s_m, c8, c2)




@dataclass(frozen=True)
class FirmwareDesign:
    """What the firmware library of a scenario is made from: its maps (SI), its sample
    period Ts [s], and the constants in internal units at that Ts."""

    maps: Maps
    Ts: float
    internal: Internal


def firmware_design(desc: Described) -> FirmwareDesign:
    fm = maps(desc)
    return FirmwareDesign(fm, desc.scenario.Ts, internal(fm, desc, desc.scenario.Ts))
