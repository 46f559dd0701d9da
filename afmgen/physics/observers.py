"""Observers of chapter 5 and the estimates they hand to the controller (5.9).

Written once, on generic arithmetic, like ``afmgen.physics.model``: the functions act on one
axis or, with :func:`afmgen.physics.model.stacked_axis`, on all three elementwise. Observer
states per axis (all estimates, SI):

  combined (5.8):  [x^_1t m, x^_2t m/s, sigma^ m/s^2, x^_1p m, x^_2p m/s]
  cascaded (5.12): [x^_1p m, x^_2p m/s, sigma^_1 m/s^2, x^_1t m, x^_2t m/s, sigma^_2 m/s^2]

sigma^ (sigma^_2) estimates M_t^-1 F_ts; sigma^_1 estimates M_p^-1 K_t x_1t.

Slips of the printed equations (docs/observers.md), selectable with ``literal = true``:
  * (5.10)/(5.13) put sigma_Fts sigma into a^_2, but sigma estimates M_t^-1 F_ts, so the
    force is M_t sigma^ (the literal product is off by M_t^-1 ~ 5e11);
  * (5.9) writes z^_2 = K_t (x^_2p - x^_2t), but the controller's z_2 is eps K_t (v_p - v_t);
  * (5.12) drives the tip EHGO with sigma^_1 - M_p^-1 K_t x^_1t, an acceleration, with
    gains beta_i/eps_h^i sized for a position error; consistent: (M_p/K_t) sigma^_1 - x^_1t.
"""

from __future__ import annotations

from dataclasses import dataclass

from afmgen.exact import power
from afmgen.physics.model import Axis
from afmgen.modelfile.types import ModelFile

STATE_NAMES = {
    "combined": ("xhat_1t", "xhat_2t", "sigma", "xhat_1p", "xhat_2p"),
    "cascaded": ("xhat_1p", "xhat_2p", "sigma_1", "xhat_1t", "xhat_2t", "sigma_2"),
}


@dataclass(frozen=True)
class Observer:
    """Observer parameters (Tables 5.1, 5.2)."""

    kind: str  # "combined" or "cascaded"
    eps_h: float
    alpha: tuple
    beta: tuple
    literal: bool
    rho: float = 1.0

    @property
    def n(self) -> int:
        """Observer states per axis."""
        return len(STATE_NAMES[self.kind])

    @staticmethod
    def from_model(model: ModelFile, kind: str) -> "Observer":
        g = model.observers[kind]
        return Observer(kind, g.eps_h, g.alpha, g.beta, g.literal, g.rho)


def combined_rhs(ax: Axis, ob: Observer, xh, y_t, y_p, u):
    """(5.8): HGO on the piezotube (alpha), EHGO on the tip with sigma^ (beta)."""
    x1t, x2t, s, x1p, x2p = xh
    a1, a2 = ob.alpha
    b1, b2, b3 = ob.beta
    eh = ob.eps_h
    k_t = ax.k_t
    et, ep = y_t - x1t, y_p - x1p
    return (
        x2t + b1 / eh * et,
        (-ax.c_t * x2t - k_t * x1t + k_t * x1p) * (1 / ax.m_t) + s + b2 / power(eh, 2) * et,
        b3 / power(eh, 3) * et,
        x2p + a1 / eh * ep,
        (-ax.c_p * x2p - ax.k_p * x1p + k_t * x1t - k_t * x1p + ax.T * u) * (1 / ax.m_p) + a2 / power(eh, 2) * ep,
    )


def cascaded_rhs(ax: Axis, ob: Observer, xh, y_p, u):
    """(5.12): EHGO on the piezotube (alpha, eps_h^rho) whose sigma^_1 drives a tip EHGO (beta)."""
    x1p, x2p, s1, x1t, x2t, s2 = xh
    a1, a2, a3 = ob.alpha
    b1, b2, b3 = ob.beta
    eh, er = ob.eps_h, power(ob.eps_h, ob.rho)
    k_t = ax.k_t
    ep = y_p - x1p
    if ob.literal:
        nu = s1 - k_t * (1 / ax.m_p) * x1t  # printed: an acceleration [m/s^2]
    else:
        nu = ax.m_p / k_t * s1 - x1t  # unit-consistent: a position [m]
    return (
        x2p + a1 / er * ep,
        (-ax.c_p * x2p - ax.k_p * x1p - k_t * x1p + ax.T * u) * (1 / ax.m_p) + s1 + a2 / power(er, 2) * ep,
        k_t * (1 / ax.m_p) * x2t + a3 / power(er, 3) * ep,
        x2t + b1 / eh * nu,
        (-ax.c_t * x2t - k_t * x1t + k_t * x1p) * (1 / ax.m_t) + s2 + b2 / power(eh, 2) * nu,
        b3 / power(eh, 3) * nu,
    )


def observer_rhs(ax: Axis, ob: Observer, xh, x_t, x_p, u):
    """d(xhat)/dt of either observer; measurements y_t = x_1t (combined only), y_p = x_1p."""
    if ob.kind == "combined":
        return combined_rhs(ax, ob, xh, x_t, x_p, u)
    return cascaded_rhs(ax, ob, xh, x_p, u)


def estimates(ax: Axis, ob: Observer, xh, x1_ref, x2_ref):
    """(5.9): (e^_1, e^_2, z^_1, z^_2, F^_ts) from the observer state, in the controller's
    coordinates of (2.11); F^_ts = M_t sigma^ [N] (literal: sigma^ itself)."""
    if ob.kind == "combined":
        x1t, x2t, s, x1p, x2p = xh
    else:
        x1p, x2p, _s1, x1t, x2t, s = xh
    z2_scale = ax.k_t if ob.literal else ax.eps * ax.k_t
    force = s if ob.literal else ax.m_t * s
    return x1t - x1_ref, x2t - x2_ref, ax.k_t * (x1p - x1t), z2_scale * (x2p - x2t), force
