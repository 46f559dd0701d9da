"""Numeric controller design (chapters 3 and 4, and the PD baseline (4.21)).

Input: a validated, typed model (``afmgen.modelfile``). Output: a :class:`Design` holding the
solved matrices (Riccati/Lyapunov solutions, gains), their relative residuals, and a
``law`` that builds the control input u [V] from e, z and F_ts on any arithmetic (CasADi
SX for code generation, numpy for reference integration). Every composite law is built
from its definitions, u = u_s(e) + u_f(z - z_s(e)); the thesis' printed closed forms are
available as ``composite = "printed"`` (see docs/design.md for the differences).

Every derived quantity (products, inverses, solves, the Riccati and Lyapunov solutions)
is formed in mpmath from the refined solutions (``afmgen.exact``) and rounded to double
once; the gains entering the law are rounded to ``GAIN_DIGITS`` significant digits from
that high-precision value. So the design is the same double on every machine, whatever
its BLAS, kernel or libm (docs/design.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from afmgen import exact
from afmgen.cache import memo
from afmgen.errors import InputError
from afmgen.design.linalg import care_mp, care_residual, lyap_mp, lyap_residual
from afmgen.physics.model import Axis, Tip, axes_from_model, blocks, stacked_axis, stacked_blocks, to_sp_coordinates
from afmgen.modelfile.types import ModelFile, Weights

GAIN_DIGITS = 12


def round_sig(a, digits: int = GAIN_DIGITS) -> np.ndarray:
    """Every entry rounded to ``digits`` significant digits from its exact value (an mpmath
    matrix, or doubles), then to double (zeros stay zero): see afmgen.exact.round_sig."""
    return exact.round_sig(a, digits)


@dataclass(frozen=True)
class Design:
    """Result of one controller design.

    ``matrices``: named numpy arrays (SI, thesis names); ``residuals``: relative residual
    of each solved matrix equation; ``law(ops, e, z, F)``: control input u [V] from the
    6-vectors e = [e_1; e_2], z = [z_1; z_2] and the 3-vector F_ts [N].
    """

    controller: str
    matrices: dict[str, np.ndarray]
    residuals: dict[str, float]
    law: Callable[..., Any]
    notes: dict[str, Any] = field(default_factory=dict)


class Ops:
    """The few vector operations a control law needs, for one arithmetic: a constant
    matrix, a constant vector (elementwise products), and vertical concatenation."""

    def __init__(self, mat: Callable, vec: Callable, vcat: Callable):
        self.mat = mat
        self.vec = vec
        self.vcat = vcat


NUMPY_OPS = Ops(mat=np.asarray, vec=np.array, vcat=lambda xs: np.concatenate([np.atleast_1d(x) for x in xs]))


def _mp_vcat(xs):
    mp = exact.mpmath()
    cols = [x if isinstance(x, mp.matrix) else mp.matrix([[x]]) for x in xs]
    return mp.matrix([[c[i, 0]] for c in cols for i in range(c.rows)])


def mp_ops() -> Ops:
    """The law's operations in mpmath (the exact linear map of a law, afmgen.design.loop)."""
    return Ops(mat=exact.to_mp, vec=exact.to_mp, vcat=_mp_vcat)


def _weights(w: Weights):
    return [w.q_e1, w.q_e2, w.q_z1, w.q_z2], np.diag(w.r)


def cost_weights(model: ModelFile, name: str) -> tuple[list[float], np.ndarray]:
    """(q_e1, q_e2, q_z1, q_z2) of the state cost J = int e'Q_e e + z'Q_z z + u'R u dt
    (4.19), and R, from the weights of controller ``name``: the linear design's are
    output weights (y = M e, (3.4)-(3.5)), so the cost holds their squares."""
    q, R = _weights(model.weights[name])
    return ([w * w for w in q] if name == "linear" else q), R


def _mp_blocks(axes: list[Axis]) -> dict:
    """The stacked blocks of (2.11) as exact mpmath matrices."""
    return {k: exact.to_mp(v) for k, v in stacked_blocks(axes).items()}


def _diag(values) -> Any:
    mp = exact.mpmath()
    return mp.diag([mp.mpf(float(v)) for v in values])


def slow_matrices(b: dict) -> tuple:
    """A_0, B_0 of the slow subsystem (3.10)/(4.4): eps = 0 in (2.11) and z_s eliminated
    with A_2s, from the stacked blocks ``b`` (mpmath matrices, or numpy: then the result is
    rounded to double once); F_ts left out (a_0's nonlinear part)."""
    mp = exact.mpmath()
    given_doubles = not isinstance(b["A11"], mp.matrix)
    m = {k: exact.to_mp(v) for k, v in b.items()} if given_doubles else b
    with mp.workdps(exact.DPS):
        iA22s = exact.inverse(m["A22s"])
        A0, B0 = m["A11"] - m["A12"] * iA22s * m["A21"], m["B1"] - m["A12"] * iA22s * m["B2"]
    return (exact.to_float(A0), exact.to_float(B0)) if given_doubles else (A0, B0)


def _floats(mats: dict) -> dict[str, np.ndarray]:
    return {k: exact.to_float(v) for k, v in mats.items()}


def linear_design(model: ModelFile) -> Design:
    """Linear near-optimal composite control of chapter 3.

    Slow problem (3.10)-(3.18) with the cross term N_0' M_0, fast problem (3.19)-(3.25),
    composite (3.26). ``M_1``, ``M_2`` are the 12x6 output maps of (3.4) (the thesis prints
    them 4x4-blocked; y has 12 entries), so the weights enter the cost squared.
    """
    mp = exact.mpmath()
    sec = model.weights["linear"]
    axes, _ = axes_from_model(model.plant)
    (qe1, qe2, qz1, qz2), R_np = _weights(sec)
    with mp.workdps(exact.DPS):
        b = _mp_blocks(axes)
        R = exact.to_mp(R_np)
        I3, Z3 = np.eye(3), np.zeros((3, 3))
        M1 = exact.to_mp(np.block([[qe1 * I3, Z3], [Z3, qe2 * I3], [Z3, Z3], [Z3, Z3]]))
        M2 = exact.to_mp(np.block([[Z3, Z3], [Z3, Z3], [qz1 * I3, Z3], [Z3, qz2 * I3]]))
        A21, A22, A22s, B2 = (b[k] for k in ("A21", "A22", "A22s", "B2"))
        iA22s, iA22 = exact.inverse(A22s), exact.inverse(A22)
        A0, B0 = slow_matrices(b)  # (3.10)
        M0 = M1 - M2 * iA22s * A21
        N0 = -(M2 * iA22s * B2)
        R0 = R + N0.T * N0  # (3.12)
        Q_s, S_s = M0.T * M0, M0.T * N0
        P_s = care_mp(A0, B0, Q_s, R0, S_s)  # (3.18)
        G0 = -exact.solve(R0, N0.T * M0 + B0.T * P_s)  # (3.17)
        Q_f = M2.T * M2
        P_f = care_mp(A22, B2, Q_f, R)  # (3.25)
        G2 = -exact.solve(R, B2.T * P_f)  # (3.24)
        G1_derived = G0 + G2 * iA22s * (A21 + B2 * G0)  # u_s + u_f(z - z_s), z_s from (3.9)
        G1_printed = (mp.eye(3) - G2 * iA22 * B2) * G0 + G2 * iA22 * A21  # (3.26) as printed
        G0r, G2r = round_sig(G0), round_sig(G2)
        Ar = round_sig(iA22s * A21)
        Br = round_sig(iA22s * B2)
        G1pr = round_sig(G1_printed)
        mats = _floats(dict(A0=A0, B0=B0, M0=M0, N0=N0, R0=R0, P_s=P_s, G0=G0, P_f=P_f, G2=G2, G1_derived=G1_derived,
                            G1_printed=G1_printed))
        Q_sd, S_sd, Q_fd = (exact.to_float(m) for m in (Q_s, S_s, Q_f))
    residuals = {"P_s (3.18)": care_residual(mats["P_s"], mats["A0"], mats["B0"], Q_sd, mats["R0"], S_sd),
                 "P_f (3.25)": care_residual(mats["P_f"], exact.to_float(A22), exact.to_float(B2), Q_fd, R_np)}

    form = sec.composite

    def law(ops: Ops, e, z, F):
        if form == "printed":
            return ops.mat(G1pr) @ e + ops.mat(G2r) @ z  # (3.26) as printed: G_1 e + G_2 z
        u_s = ops.mat(G0r) @ e  # (3.17)
        z_s = -(ops.mat(Ar) @ e + ops.mat(Br) @ u_s)  # (3.9)
        return u_s + ops.mat(G2r) @ (z - z_s)  # (3.24), (3.26)

    return Design("linear", mats, residuals, law, notes={"composite": form})


def nonlinear_design(model: ModelFile) -> Design:
    """Nonlinear near-optimal composite control of chapter 4 with s(e) = 0.

    P_s from the Lyapunov equation (4.9), u_s (4.10) with s_0 (4.5), z_s (4.3),
    P_f from the Riccati equation (4.16), u_f (4.15), composite (4.18).
    """
    mp = exact.mpmath()
    sec = model.weights["nonlinear"]
    axes, _ = axes_from_model(model.plant)
    (qe1, qe2, qz1, qz2), R_np = _weights(sec)
    form = sec.composite
    with mp.workdps(exact.DPS):
        b = _mp_blocks(axes)
        R = exact.to_mp(R_np)
        Q_e = _diag([qe1] * 3 + [qe2] * 3)
        Q_z = _diag([qz1] * 3 + [qz2] * 3)
        A21, A2, A2s, B2 = (b[k] for k in ("A21", "A22", "A22s", "B2"))
        iA2s = exact.inverse(A2s)
        A0, B0 = slow_matrices(b)  # (4.4); A0 is the linear part of a_0
        P_s = lyap_mp(A0, Q_e)  # (4.9)
        S0 = B2.T * iA2s.T * Q_z * iA2s  # s_0(e) = S0 a_2(e) (4.5), s = 0
        R0 = R + S0 * B2  # (4.5)
        P_f = care_mp(A2, B2, Q_z, R)  # (4.16)
        K_f = -exact.solve(R, B2.T * P_f)  # (4.15)
        iA = iA2s if form == "derived" else exact.inverse(A2)  # (4.18) prints A_2^-1
        A21r, f2r = round_sig(A21), round_sig(b["f2"])
        S0r = round_sig(S0)
        Hs = round_sig(exact.solve(R0, B0.T * P_s / 2))
        iR0 = round_sig(exact.inverse(R0))
        iAr, B2r, K_fr = round_sig(iA), round_sig(B2), round_sig(K_f)
        mats = _floats(dict(A0=A0, B0=B0, Q_e=Q_e, Q_z=Q_z, R=R, R0=R0, S0=S0, P_s=P_s, P_f=P_f, K_f=K_f))
    residuals = {"P_s (4.9)": lyap_residual(mats["P_s"], mats["A0"], mats["Q_e"]),
                 "P_f (4.16)": care_residual(mats["P_f"], exact.to_float(A2), exact.to_float(B2), mats["Q_z"], R_np)}

    def law(ops: Ops, e, z, F):
        a_2 = ops.mat(A21r) @ e + ops.mat(f2r) @ F  # a_2(e) (2.11)
        u_s = -(ops.mat(iR0) @ (ops.mat(S0r) @ a_2) + ops.mat(Hs) @ e)  # (4.10)
        z_s = -(ops.mat(iAr) @ (a_2 + ops.mat(B2r) @ u_s))  # (4.3)
        return u_s + ops.mat(K_fr) @ (z - z_s)  # (4.15), (4.18)

    return Design("nonlinear", mats, residuals, law, notes={"composite": form})


def linearised_axis(ax: Axis, k_F: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of one axis of (2.11) linearised at the origin, in x = [e_1, e_2, z_1, z_2].

    ``k_F`` is the slope of the interaction force seen by the linearisation [N/m]
    (f_ts'(0) on the z axis; 0 where the force is left out). Element-wise operations only
    (one IEEE operation per entry: the same double on every machine).
    """
    bl = {k: np.asarray(v, dtype=float) for k, v in blocks(ax).items()}
    C1 = np.array([1.0, 0.0])
    top = np.hstack([bl["A11"] + np.outer(k_F * bl["f1"][:, 0], C1), bl["A12"]])
    bot = np.hstack([bl["A21"] + np.outer(k_F * bl["f2"][:, 0], C1), bl["A22"]]) / ax.eps
    A = np.vstack([top, bot])
    B = np.vstack([bl["B1"], bl["B2"] / ax.eps])
    return A, B


def fts_slope(tip: Tip) -> float:
    """d f_ts / d x_1z at x_1z = 0 [N/m], in closed form from (2.4), evaluated in mpmath
    and rounded once."""
    mp = exact.mpmath()
    with mp.workdps(exact.DPS):
        zb, R_H, A_H, r_t = (mp.mpf(float(v)) for v in (tip.z_b, tip.R_H, tip.A_H, tip.r_t))
        return float(-8 * R_H * r_t / (180 * zb**9) + 2 * A_H * r_t / (6 * zb**3))


def pd_design(model: ModelFile) -> Design:
    """PD baseline (4.21): u = K_pe e_1 + K_de e_2 + K_pz z_1 + K_dz z_2, diagonal gains.

    Tuning (the thesis gives no gains): on each axis the four gains act on all four states
    of (2.11), so the PD is a static state feedback, and the gains minimising the cost
    (4.19) J = int e'Q_e e + z'Q_z z + u'R u dt of a linear model, for every initial
    state, are that model's LQR gains. The PD does not know F_ts, so it is tuned on the
    mechanics alone ((2.11) linearised with F_ts = 0); tuning on f_ts'(0) instead gives a
    positive z position gain that leans on the linearised 5.7 N/m force spring, which the
    real force does not provide 3 nm away, and the loop diverges from Table 3.2. The
    weights are those of the section named by ``controller.pd.weights``. See docs/design.md.
    """
    mp = exact.mpmath()
    src = model.pd_weights
    (qe1, qe2, qz1, qz2), R = cost_weights(model, src)
    axes, _ = axes_from_model(model.plant)
    Q = np.diag([qe1, qe2, qz1, qz2])
    gains, residuals, Ps = [], {}, []
    with mp.workdps(exact.DPS):
        for i, ax in enumerate(axes):
            A, B = linearised_axis(ax)
            Ri = R[i : i + 1, i : i + 1]
            Pm = care_mp(exact.to_mp(A), exact.to_mp(B), exact.to_mp(Q), exact.to_mp(Ri))
            P = exact.to_float(Pm)
            residuals[f"P_{'xyz'[i]} (PD tuning)"] = care_residual(P, A, B, Q, Ri)
            gains.append(-exact.solve(exact.to_mp(Ri), exact.to_mp(B).T * Pm))
            Ps.append(P)
        # rows: axes; columns: K_pe, K_de, K_pz, K_dz, each rounded from its exact value
        g = np.vstack([round_sig(k) for k in gains])
    K_pe, K_de, K_pz, K_dz = (np.diag(g[:, j]) for j in range(4))

    def law(ops: Ops, e, z, F):
        u_s = ops.mat(K_pe) @ e[0:3] + ops.mat(K_de) @ e[3:6]  # (4.21)
        u_f = ops.mat(K_pz) @ z[0:3] + ops.mat(K_dz) @ z[3:6]
        return u_s + u_f

    mats = dict(K_pe=K_pe, K_de=K_de, K_pz=K_pz, K_dz=K_dz)
    for i, P in enumerate(Ps):
        mats[f"P_{'xyz'[i]}"] = P
    return Design("pd", mats, residuals, law, notes={"weights": src})


DESIGNERS = {"linear": linear_design, "nonlinear": nonlinear_design, "pd": pd_design}


_DESIGNS = memo("afmgen.design.laws.designs")  # (model sha256, controller) -> Design


def design(model: ModelFile, controller: str) -> Design:
    """Design the named controller ("linear", "nonlinear" or "pd") for a validated model.

    Solved once per (model content hash, controller) in a process: the scenarios that
    share a controller (the observer loops reuse the nonlinear law) share its design."""
    if controller not in DESIGNERS:
        raise InputError(f"controller: must be one of {', '.join(DESIGNERS)}, got {controller!r}")
    key = (model.sha256, controller)
    if key not in _DESIGNS:
        _DESIGNS[key] = DESIGNERS[controller](model)
    return _DESIGNS[key]


def controller(ops: Ops, d: Design, axes: list[Axis], fts_fn: Callable, law: Callable | None = None) -> Callable:
    """u(x, ref) [V] of design ``d`` at physical state x (12) and reference
    ref = [x_1*(3), x_2*(3)]. ``law`` replaces ``d.law`` (e.g. by its collapsed form).

    Maps the physical state to the controllers' coordinates (2.5)/(2.11) and evaluates the
    law; ``fts_fn(x1z)`` supplies f_ts (2.4) on the same arithmetic. The per-model
    constants are computed once, here, not per call.
    """
    vax = stacked_axis(axes, ops.vec)

    def u(x, ref):
        x_t = x[0:3]
        e1, e2, z1, z2 = to_sp_coordinates(vax, x_t, x[3:6], x[6:9], x[9:12], ref[0:3], ref[3:6])
        F = ops.vcat([0 * x_t[0:1], 0 * x_t[1:2], fts_fn(x_t[2:3] - ref[2:3])])
        return (law or d.law)(ops, ops.vcat([e1, e2]), ops.vcat([z1, z2]), F)

    return u
