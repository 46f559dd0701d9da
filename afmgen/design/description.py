"""One scenario, described once: parameters, designed law, observer, loop, firmware maps.

``describe(model, scenario)`` is the only way later stages (code generation, build,
run, verify, report) see a scenario. It validates the choice, solves the design once,
assembles the closed loop once, and returns a frozen :class:`Description`, memoised by
the model's content hash and the scenario name. Its JSON form (:meth:`Description.json`)
is written as ``design.json`` next to the generated code and is the context the C and
Python templates are rendered from; its sha256 keys the build cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable

import casadi as cs
import numpy as np

from afmgen import __version__, abi, exact
from afmgen.cache import memo
from afmgen.design import firmware
from afmgen.design.laws import Design, design
from afmgen.design.loop import N_U, N_X, SCAN_MODES, SURFACE, Loop, assemble, collapsed_law, law_matrix
from afmgen.design.firmware import FirmwareDesign
from afmgen.physics.model import Axis, Tip, axes_from_model, initial_state
from afmgen.physics.observers import STATE_NAMES, Observer
from afmgen.errors import InputError
from afmgen.modelfile import facts
from afmgen.modelfile.types import ModelFile, Scenario


@dataclass(frozen=True, eq=False)
class Description:
    """Everything that determines a scenario's code and runs (SI throughout).

    ``law`` is the control law u(e, z, F_ts) [V] as the generated C evaluates it (the
    linear map ``law_gains`` = K with u = K [e; z; F_ts] when the law is linear, the
    law as written otherwise); ``loop`` the CasADi kernels and Jacobians; ``x0`` the
    initial state [x_t, v_t, x_p, v_p, observer states] of Table 3.2; ``firmware`` the
    sampled-data design of the controller library, computed on first use.
    """

    model: ModelFile
    scenario: Scenario
    axes: tuple[Axis, Axis, Axis]
    tip: Tip
    design: Design
    law_gains: np.ndarray | None
    law: Callable[..., Any]
    observer: Observer | None
    loop: Loop
    x0: np.ndarray

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def z_b(self) -> float:
        """Force equilibrium z_b [m] of (2.4)."""
        return float(self.tip.z_b)

    @cached_property
    def firmware(self) -> FirmwareDesign:
        return firmware.firmware_design(self)

    def json(self) -> dict[str, Any]:
        """The description as plain JSON data (the content of ``design.json``): the loop's
        part (:meth:`loop_json`) and the firmware's, which is computed on first use."""
        return self._json

    def loop_json(self) -> dict[str, Any]:
        """:meth:`json` without its ``firmware`` section: everything a continuous run, its
        build and its derived results depend on. The firmware is made from these numbers
        (its inputs, Ts, law, eps_h_scale, dlqr weights, are in ``parameters``), so they
        need not compute it."""
        return self._loop_json

    @cached_property
    def _json(self) -> dict[str, Any]:
        fw = self.firmware
        it, fm = fw.internal, fw.maps
        return {
            **self._loop_json,
            "firmware": {
                "Ts": fw.Ts,
                "y_index": list(fm.y_index),
                "y_units": fm.y_units,
                "xhat_units": list(fm.xhat_units),
                "uses_force": bool(fm.k_F is not None and np.any(fm.k_F != 0)),
                "internal": {
                    "y_scale": it.y_scale.tolist(), "ref_scale": it.ref_scale.tolist(),
                    "xhat_scale": it.xhat_scale.tolist(), "law": it.law.tolist(),
                    "obs": None if it.obs is None else it.obs.tolist(),
                    "z_b": it.z_b, "c8": it.c8, "c2": it.c2,
                },
            },
        }

    @cached_property
    def _loop_json(self) -> dict[str, Any]:
        sc, lp = self.scenario, self.loop
        K = self.law_gains
        gains = {} if K is None else {"law_gains": {"K_e": K[:, 0:6].tolist(), "K_z": K[:, 6:12].tolist(),
                                                     "K_F": K[:, 12:15].tolist()}}
        Ls, scale = exact.balance(lp.L)
        params = self.model.parameters()
        params.pop("scenarios")
        return {
            "afmgen_version": __version__,
            "casadi_version": cs.__version__,
            "mpmath_version": exact.mpmath().__version__,
            "model_file": self.model.name,
            "model_sha256": self.model.sha256,
            "scenario": sc.name,
            "controller": self.design.controller,
            "controller_notes": {**self.design.notes, **gains},
            "parameters": _jsonable(params),
            "options": {**dataclasses.asdict(sc.options), "Ts": sc.Ts},
            "design_matrices": _jsonable(self.design.matrices),
            "design_residuals": self.design.residuals,
            "integrators": list(facts.INTEGRATOR_NAMES),
            "observer": lp.observer,
            "observer_states": list(STATE_NAMES[lp.observer]) if lp.observer else [],
            "n_x": N_X,
            "n_u": N_U,
            "n_p": abi.p_layout(bool(lp.scan)).size,
            "n_w": lp.n_w,
            "n_a": lp.n_a,
            **({"scan": lp.scan, "n_s": lp.n_s, "surface": list(SURFACE)} if lp.scan else {}),
            "z_b": self.z_b,
            "x0": self.x0.tolist(),
            "linearisation": {"J": lp.J.tolist(), "L": lp.L.tolist(), "imex_scaling": scale.tolist(),
                              "L_scaled": Ls.tolist()},
            "abi": abi.describe_abi(bool(lp.scan)),
        }

    @cached_property
    def sha256(self) -> str:
        """Content hash of :meth:`json` (keys the firmware's builds; its first digits are the
        firmware library's build id)."""
        return hashlib.sha256(json.dumps(self.json(), sort_keys=True).encode()).hexdigest()

    @cached_property
    def loop_sha256(self) -> str:
        """Content hash of :meth:`loop_json` (keys the simulation's builds and the results
        derived from the loop; computing it does not compute the firmware)."""
        return hashlib.sha256(json.dumps(self.loop_json(), sort_keys=True).encode()).hexdigest()


def _jsonable(a):
    if isinstance(a, float) and not np.isfinite(a):
        return str(a)  # "inf" (an unbounded amplifier): strict JSON has no infinity
    if isinstance(a, np.ndarray):
        return a.tolist()
    if isinstance(a, dict):
        return {k: _jsonable(v) for k, v in a.items()}
    if isinstance(a, (list, tuple)):
        return [_jsonable(v) for v in a]
    return a


_MEMO = memo("afmgen.design.description.descriptions")  # (model sha256, model name, scenario, scan) -> Description


def describe(model: ModelFile, scenario: str, scan: str | None = None) -> Description:
    """The :class:`Description` of ``scenario`` in ``model`` (InputError for an unknown
    scenario), built once per (model content hash, scenario, scan) in a process. ``scan``
    ("gap" or "force") describes the imaging loop of the scenario instead
    (afmgen.design.loop.assemble); the force mode needs the model's [scan] section."""
    sc = model.scenario(scenario)
    if scan is not None and scan not in SCAN_MODES:
        raise InputError(f"--mode: must be one of {', '.join(SCAN_MODES)}, got {scan!r}")
    if scan == "force" and model.scan is None:
        raise InputError(f"{model.name}: scan: the force mode needs a [scan] section (force_setpoint, k_i, k_p, settle)")
    key = (model.sha256, model.name, scenario, scan)  # the name is part of the description (banners, design.json)
    if key not in _MEMO:
        axes, tip = axes_from_model(model.plant)
        d = design(model, sc.controller)
        K = law_matrix(d)
        law = collapsed_law(d, K)
        ob = Observer.from_model(model, sc.observer) if sc.observer else None
        loop = assemble(model, sc, d, ob, axes, tip, law, scan=scan)
        # the observer and the amplifier start at 0 (V), the force loop's zeta at 0 m
        x0 = np.concatenate([initial_state(model), np.zeros(loop.n_o + loop.n_a + loop.n_s)])
        _MEMO[key] = Description(model, sc, tuple(axes), tip, d, K, law, ob, loop, x0)
    return _MEMO[key]
