"""The AFM model of chapter 2, written once and evaluated on any arithmetic.

Every function here uses only ``+ - * /`` and powers on its arguments, so the same code builds
CasADi SX expressions (for code generation), sympy expressions (for proofs and LaTeX)
and numpy/float values (for design and for the reference integrators). All matrices of
the thesis are diagonal per axis (M_t, M_p, K_t, K_p, D_t, D_p, T), so the model is
written per axis; :func:`stack_axes` assembles the thesis' 3-axis block matrices in its
ordering e = [e_1 (x,y,z), e_2 (x,y,z)], z = [z_1 (x,y,z), z_2 (x,y,z)].

Coordinates (SI):
  physical plant (2.2): x_t [m], v_t [m/s], x_p [m], v_p [m/s]; input u [V];
      x_tz is measured from the force equilibrium z_b, so the tip-sample gap is z_b + x_tz.
  singular-perturbation form (2.11): e_1 = x_t - x_1* [m], e_2 = v_t - x_2* [m/s],
      z_1 = K_t (x_p - x_t) [N], z_2 = eps * dz_1/dt [N/s], with K_t = K_t*/eps^2 (2.10).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from afmgen.exact import power, sixth_root_ratio
from afmgen.modelfile.types import ModelFile, Plant


def _numbers(*vs) -> bool:
    return all(isinstance(v, (int, float, np.floating)) for v in vs)


@dataclass(frozen=True)
class Axis:
    """Parameters of one axis i (Table 3.1). Fields may be floats or symbols."""

    m_t: Any  # kg, tip mass
    m_p: Any  # kg, piezotube mass m_pi
    k_t_star: Any  # N/m, K_t* (2.10)
    k_p: Any  # N/m
    c_t: Any  # N s/m
    c_p: Any  # N s/m
    T: Any  # N/V
    eps: Any  # 1

    @property
    def k_t(self):
        """Cantilever stiffness K_t = K_t*/eps^2 (2.10) [N/m]."""
        return self.k_t_star / power(self.eps, 2)

    # Coefficients of (2.11), below it in the thesis.
    @property
    def sigma_e1(self):
        return self.k_t_star * self.k_p / self.m_p  # M_p^-1 K_t* K_p

    @property
    def sigma_e2(self):
        return self.k_t_star * (self.m_p * self.c_t / self.m_t - self.c_p) / self.m_p  # M_p^-1 K_t*(M_p M_t^-1 D_t - D_p)

    @property
    def sigma_Fts(self):
        return self.k_t_star * self.m_p / self.m_t / self.m_p  # M_p^-1 K_t* M_p M_t^-1

    @property
    def b_2(self):
        return self.k_t_star * self.T / self.m_p  # lower block of B_2: M_p^-1 K_t* T


@dataclass(frozen=True)
class Tip:
    """Van der Waals parameters of (2.4)."""

    A_H: Any  # J, attractive Hamaker constant
    R_H: Any  # J m^6, repulsive Hamaker constant
    r_t: Any  # m, tip radius

    @property
    def z_b(self):
        """Force equilibrium z_b [m]: f_ts = 0 at the gap z_b, i.e. z_b^6 = R_H/(30 A_H)
        (for numbers: the sixth root of the exact quotient, rounded to double once)."""
        return sixth_root_ratio(self.R_H, self.A_H, 30) if _numbers(self.R_H, self.A_H) else (self.R_H / (30 * self.A_H)) ** (1 / 6)


def f_ts(x1z, tip: Tip, z_b=None):
    """Tip-sample force (2.4) [N] at tip height x_1z [m] above z_b (positive = repulsive)."""
    gap = (tip.z_b if z_b is None else z_b) + x1z
    inv_g2 = 1 / gap**2  # one division: f = R_H r_t/180 g^-8 - A_H r_t/6 g^-2
    return (tip.R_H * tip.r_t / 180) * inv_g2**4 - (tip.A_H * tip.r_t / 6) * inv_g2


def f_ts_local(x1z, tip: Tip, z_b, h, a_A, a_R):
    """Tip-sample force (2.4) [N] over a sample: the sphere-plane force at the local gap
    z_b + x_1z - h [m] to the tip-dilated surface of height h [m] under the tip, with the
    local Hamaker constants a_A A_H and a_R R_H (a_A, a_R: scale factors, 1 on the
    thesis' sample). h = 0, a_A = a_R = 1 is :func:`f_ts`."""
    gap = z_b + x1z - h
    inv_g2 = 1 / gap**2
    return (a_R * tip.R_H * tip.r_t / 180) * inv_g2**4 - (a_A * tip.A_H * tip.r_t / 6) * inv_g2


def scan_reference(t, half_size, line_period, line_step, settle, m):
    """Lateral reference of a raster frame [x*, y*, vx*, vy*] (m, m/s) at time t [s].

    The tip rests at the frame's first pixel (x* = -half_size, y* = 0) until ``settle``
    [s]; then each line of period ``line_period`` is a trace from -half_size to
    +half_size and a retrace back, and y* steps by ``line_step`` at the start of each line
    (at x* = -half_size, a turnaround). ``m`` supplies floor, fabs and sign."""
    tau = t - settle
    run = (tau + m.fabs(tau)) / 2  # 0 while settling
    s = run / line_period
    ph = s - m.floor(s)  # phase in the line, [0, 1): trace [0, 1/2), retrace [1/2, 1)
    x = -half_size + 2 * half_size * (1 - m.fabs(1 - 2 * ph))
    moving = (m.sign(tau) + 1) / 2
    vx = moving * 4 * half_size / line_period * m.sign(1 - 2 * ph)
    y = line_step * m.floor(s)
    return x, y, vx, 0 * s


def plant_rhs(ax: Axis, x_t, v_t, x_p, v_p, u, F):
    """Physical plant (2.1)/(2.2) on one axis: returns (dx_t, dv_t, dx_p, dv_p).

    M_t a_t + D_t v_t + K_t (x_t - x_p) = F_ts;  M_p a_p + D_p v_p + K_p x_p - K_t (x_t - x_p) = T u.
    """
    k_t = ax.k_t
    # multiplied by the inverse masses (constants at generation time) rather than divided
    a_t = (F - ax.c_t * v_t - k_t * (x_t - x_p)) * (1 / ax.m_t)
    a_p = (ax.T * u - ax.c_p * v_p - ax.k_p * x_p + k_t * (x_t - x_p)) * (1 / ax.m_p)
    return v_t, a_t, v_p, a_p


def plant_vector(axes, x, u, F) -> list:
    """The 3-axis plant (2.2): d/dt of x = [x_t(3), v_t(3), x_p(3), v_p(3)], component-major
    like x, from :func:`plant_rhs` per axis; ``F`` = [F_x, F_y, F_z] [N]."""
    dx = [plant_rhs(ax, x[i], x[3 + i], x[6 + i], x[9 + i], u[i], F[i]) for i, ax in enumerate(axes)]
    return [dx[i][j] for j in range(4) for i in range(3)]


def vibration_rhs(ax: Axis, x1, x2, z1, zbar2, u, F):
    """Vibration form (2.3) on one axis with the unscaled K_t: returns (dx1, dx2, dz1, dzbar2)."""
    m_t, m_p, k_t, k_p, c_t, c_p = ax.m_t, ax.m_p, ax.k_t, ax.k_p, ax.c_t, ax.c_p
    s_x1 = k_t * k_p / m_p
    s_x2 = k_t * (m_p * c_t / m_t - c_p) / m_p
    s_z1 = (k_t * m_p / m_t + k_t + k_p) / m_p
    s_z2 = c_p / m_p
    s_u = k_t * ax.T / m_p
    s_F = k_t * m_p / m_t / m_p
    dx2 = (-c_t * x2 + z1 + F) / m_t
    dzbar2 = -s_x1 * x1 + s_x2 * x2 - s_z1 * z1 - s_z2 * zbar2 + s_u * u - s_F * F
    return x2, dx2, zbar2, dzbar2


def blocks(ax: Axis) -> dict[str, list[list[Any]]]:
    """Per-axis blocks of (2.11)/(3.4)/(3.8)/(4.2) as nested lists (2x2, or 2x1 for B).

    a_1(e) = A11 e + A12 [F_ts; 0]-term, a_2(e) = A21 e + [0; -sigma_Fts F_ts] (2.11);
    A1 = A12, A2 = A22 (with eps), A2s = A22s (eps = 0), B1 = 0, B2 = [0; M_p^-1 K_t* T].
    """
    eps = ax.eps
    s_z1 = (ax.k_t_star * ax.m_p / ax.m_t + ax.k_t_star + power(eps, 2) * ax.k_p) / ax.m_p
    s_z1s = (ax.k_t_star * ax.m_p / ax.m_t + ax.k_t_star) / ax.m_p
    s_z2 = eps * ax.c_p / ax.m_p
    return {
        "A11": [[0, 1], [0, -ax.c_t / ax.m_t]],
        "A12": [[0, 0], [1 / ax.m_t, 0]],
        "A21": [[0, 0], [-ax.sigma_e1, ax.sigma_e2]],
        "A22": [[0, 1], [-s_z1, -s_z2]],
        "A22s": [[0, 1], [-s_z1s, 0]],
        "B1": [[0], [0]],
        "B2": [[0], [ax.b_2]],
        # how F_ts enters: a_1 += f1 F_ts, a_2 += f2 F_ts
        "f1": [[0], [1 / ax.m_t]],
        "f2": [[0], [-ax.sigma_Fts]],
    }


def a1(ax: Axis, e1, e2, F):
    """a_1(e) of (2.5)/(2.11): [e_2; -M_t^-1 D_t e_2 + M_t^-1 F_ts(e_1)]."""
    return e2, (-ax.c_t * e2 + F) / ax.m_t


def a2(ax: Axis, e1, e2, F):
    """a_2(e) of (2.11): [0; -sigma_e1 e_1 + sigma_e2 e_2 - sigma_Fts F_ts(e_1)]."""
    return 0 * e1, -ax.sigma_e1 * e1 + ax.sigma_e2 * e2 - ax.sigma_Fts * F


def sp_rhs(ax: Axis, e1, e2, z1, z2, u, F):
    """Singular-perturbation form (2.11) on one axis: returns (de1, de2, eps dz1, eps dz2)."""
    b = blocks(ax)
    a1_1, a1_2 = a1(ax, e1, e2, F)
    a2_1, a2_2 = a2(ax, e1, e2, F)
    A12, A22, B2 = b["A12"], b["A22"], b["B2"]
    de1 = a1_1 + A12[0][0] * z1 + A12[0][1] * z2
    de2 = a1_2 + A12[1][0] * z1 + A12[1][1] * z2
    ez1 = a2_1 + A22[0][0] * z1 + A22[0][1] * z2 + B2[0][0] * u
    ez2 = a2_2 + A22[1][0] * z1 + A22[1][1] * z2 + B2[1][0] * u
    return de1, de2, ez1, ez2


def to_sp_coordinates(ax: Axis, x_t, v_t, x_p, v_p, x1_ref=0, x2_ref=0):
    """Physical state -> (e_1, e_2, z_1, z_2) of (2.5)/(2.11)."""
    return x_t - x1_ref, v_t - x2_ref, ax.k_t * (x_p - x_t), ax.eps * ax.k_t * (v_p - v_t)


def from_initial(ax: Axis, x_t, v_t, z_1, z_2):
    """Table 3.2 values (x_t, v_t, z_1, z_2) -> physical (x_t, v_t, x_p, v_p).

    x_p = x_t + z_1/K_t and v_p = v_t + z_2/(eps K_t), the inverse of (2.11)'s z.
    """
    return x_t, v_t, x_t + z_1 / ax.k_t, v_t + z_2 / (ax.eps * ax.k_t)


def raster_reference(t, amplitude_x, line_period, line_step_y, m):
    """Lateral raster reference [x_1*(3) m, x_2*(3) m/s] at time t [s].

    x* is a triangle in [-A, A] that starts at 0 rising (one trace + retrace per line
    period), y* a staircase that steps by line_step_y once per line, z* = 0 (the force
    equilibrium). ``m`` supplies floor, fabs and sign (casadi or numpy). Amplitude 0 and
    step 0 give the zero reference.
    """
    s = t / line_period
    ph = s + 0.25 - m.floor(s + 0.25)  # triangle phase in [0, 1)
    x_ref = amplitude_x * (1 - 4 * m.fabs(ph - 0.5))
    y_ref = line_step_y * m.floor(s)
    vx_ref = -4 * amplitude_x / line_period * m.sign(ph - 0.5)
    zero = 0 * s
    return x_ref, y_ref, zero, vx_ref, zero, zero


def raster_voltage_need(plant, amplitude_x: float, line_period: float) -> float:
    """A lower bound [V] of the x-axis voltage a raster needs (docs/amplifier.md): to
    follow the triangle of amplitude A and speed v = 4 A / line_period the piezotube must,
    just before a reversal, hold x_p = A while moving at v, so (2.2) asks T u = k_p A + c_p v
    at least (the mass and the cantilever's pull only add to it)."""
    v = 4.0 * amplitude_x / line_period
    return (plant.k_p[0] * amplitude_x + plant.c_p[0] * v) / plant.T[0]


def shortest_line_period(plant, amplitude_x: float, u_max: float) -> float:
    """The shortest line period [s] for which :func:`raster_voltage_need` stays within
    u_max [V] on x; inf when even a static deflection A needs more."""
    room = plant.T[0] * u_max - plant.k_p[0] * amplitude_x
    return 4.0 * amplitude_x * plant.c_p[0] / room if room > 0 else float("inf")


# ---------------------------------------------------------------------------------------
# numeric views


def axes_from_model(p: Plant) -> tuple[list[Axis], Tip]:
    """The three numeric :class:`Axis` objects and the :class:`Tip` of a model's plant."""
    axes = [
        Axis(m_t=p.m_t, m_p=p.m_p[i], k_t_star=p.k_t_star[i], k_p=p.k_p[i], c_t=p.c_t[i], c_p=p.c_p[i], T=p.T[i],
             eps=p.epsilon)
        for i in range(3)
    ]
    return axes, Tip(A_H=p.A_H, R_H=p.R_H, r_t=p.r_t)


def stacked_axis(axes: list[Axis], vec=np.array) -> Axis:
    """One :class:`Axis` whose fields are (x, y, z) vectors built by ``vec`` (numpy array or
    CasADi DM), so the per-axis functions act on all three axes elementwise."""
    return Axis(**{k: vec([float(getattr(ax, k)) for ax in axes]) for k in Axis.__dataclass_fields__})


def stack_axes(per_axis: list) -> np.ndarray:
    """Assemble three per-axis (r x c) blocks into the thesis' (3r x 3c) matrix.

    Entry (bi, bj) of axis a goes to row 3*bi + a, column 3*bj + a: e.g. the 2x2 per-axis
    A22 becomes the 6x6 A_2 = [[0, I], [-sigma_z1, -sigma_z2]] of (2.11).
    """
    mats = [np.asarray(m, dtype=float) for m in per_axis]
    r, c = mats[0].shape
    out = np.zeros((3 * r, 3 * c))
    for a, m in enumerate(mats):
        for bi in range(r):
            for bj in range(c):
                out[3 * bi + a, 3 * bj + a] = m[bi, bj]
    return out


def stacked_blocks(axes: list[Axis]) -> dict[str, np.ndarray]:
    """Numeric 3-axis blocks of (2.11)/(3.4): A11, A12, A21, A22, A22s, B1, B2, f1, f2."""
    per = [blocks(ax) for ax in axes]
    return {k: stack_axes([p[k] for p in per]) for k in per[0]}


def initial_state(model: ModelFile) -> np.ndarray:
    """Physical initial state [x_t(3), v_t(3), x_p(3), v_p(3)] from Table 3.2 (SI)."""
    axes, _ = axes_from_model(model.plant)
    ini = model.initial
    cols = [from_initial(ax, ini.x_t[i], ini.v_t[i], ini.z_1[i], ini.z_2[i]) for i, ax in enumerate(axes)]
    return np.array([cols[i][j] for j in range(4) for i in range(3)], dtype=float)
