"""Butcher tableaux of the fixed-step methods and of the adaptive Dormand-Prince pair, and
the IMEX method's constants (data, shared by codegen and stability)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

@dataclass(frozen=True)
class Tableau:
    """Explicit Runge-Kutta method: nodes c, matrix a (lower triangular), weights b."""

    name: str
    order: int
    c: tuple
    a: tuple
    b: tuple


def _F(*xs):  # a tuple of exact fractions
    return tuple(Fraction(x) for x in xs)


F_ = Fraction
INTEGRATORS = [
    Tableau("euler", 1, _F(0), ((),), _F(1)),
    Tableau("heun", 2, _F(0, 1), ((), _F(1)), _F(F_(1, 2), F_(1, 2))),
    Tableau(
        "rk4", 4, _F(0, F_(1, 2), F_(1, 2), 1), ((), _F(F_(1, 2)), _F(0, F_(1, 2)), _F(0, 0, 1)),
        _F(F_(1, 6), F_(1, 3), F_(1, 3), F_(1, 6)),
    ),
    # Dormand-Prince 5(4), its 5th-order solution used at a fixed step.
    Tableau(
        "dopri5", 5,
        _F(0, F_(1, 5), F_(3, 10), F_(4, 5), F_(8, 9), 1),
        (
            (),
            _F(F_(1, 5)),
            _F(F_(3, 40), F_(9, 40)),
            _F(F_(44, 45), F_(-56, 15), F_(32, 9)),
            _F(F_(19372, 6561), F_(-25360, 2187), F_(64448, 6561), F_(-212, 729)),
            _F(F_(9017, 3168), F_(-355, 33), F_(46732, 5247), F_(49, 176), F_(-5103, 18656)),
        ),
        _F(F_(35, 384), 0, F_(500, 1113), F_(125, 192), F_(-2187, 6784), F_(11, 84)),
    ),
]



@dataclass(frozen=True)
class Embedded:
    """An explicit embedded pair with a continuous extension, first same as last: nodes c and
    matrix a of all its stages (the last row of a is the solution's weights), the error
    weights e = b - b^ and the weights d of the dense output's extra term."""

    name: str
    order: int
    c: tuple
    a: tuple
    e: tuple
    d: tuple


# Dormand-Prince 5(4) with the 4th-order continuous extension (Hairer, Norsett, Wanner),
# the adaptive dopri54: the stages of dopri5, then its weights as the 7th stage.
_DP = INTEGRATORS[3]
DOPRI54 = Embedded(
    "dopri54", 5, _DP.c + _F(1), _DP.a + (_DP.b,),
    _F(F_(71, 57600), 0, F_(-71, 16695), F_(71, 1920), F_(-17253, 339200), F_(22, 525), F_(-1, 40)),
    _F(F_(-12715105075, 11282082432), 0, F_(87487479700, 32700410799), F_(-10690763975, 1880347072),
       F_(701980252875, 199316789632), F_(-1453857185, 822651844), F_(69997945, 29380423)),
)

# IMEX ARS(2,2,2) (Ascher, Ruuth, Spiteri 1997): gamma = 1 - 1/sqrt(2), delta = 1 - 1/(2 gamma)
# (sqrt and the divisions are IEEE operations: the same doubles everywhere).
IMEX_GAMMA = 1.0 - math.sqrt(0.5)
IMEX_DELTA = 1.0 - 1.0 / (2.0 * IMEX_GAMMA)
