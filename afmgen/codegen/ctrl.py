"""The firmware target: ``<p>_ctrl.c/.h`` (double, API prefix <p>) and
``<p>_ctrl_f32.c/.h`` (float, prefix <p>_f32), rendered from one template pair.

Every constant comes from the description JSON's ``firmware`` section (internal units
nm, us, nN, V; see ``afmgen.design.firmware``). Each header names its build: ``<Q>_CTRL_BUILD``
is the first 16 hex digits of the description's sha256 (:func:`build_id`), and the source
stops with ``#error`` when compiled against a header whose build differs."""

from __future__ import annotations

import numpy as np

from afmgen.codegen.render import banner, c_literal, c_name, environment, observer_state_doc, state_rows, status_rows
from afmgen.design.description import Description
from afmgen.design.firmware import UNITS
from afmgen.modelfile import facts

_LAW_EQ = {"linear": "(3.26)", "nonlinear": "(4.18)", "pd": "(4.21)"}
NEGLIGIBLE = 1e-24  # relative to the row's largest coefficient, internal units


def _rows(M: np.ndarray, names: list[str], real: str) -> list[list[tuple[str, str]]]:
    """Sparse rows of M as (literal, operand) terms. A term whose coefficient is below
    NEGLIGIBLE times the row's largest is left out: in the internal units all signals are
    within a few decades of 1, so such a term is far below the double rounding of the sum
    (the cascade's discretised observer at 2e-13 s has entries of 1e-36)."""
    out = []
    for row in M:
        big = np.max(np.abs(row)) if row.size else 0.0
        out.append([(c_literal(c, real), names[j]) for j, c in enumerate(row) if c != 0 and abs(c) >= NEGLIGIBLE * big])
    return out


def build_id(desc: Description) -> str:
    """The build identity of a scenario's library: the first 16 hex digits of the
    description's sha256 (``desc.sha256``, the hash of design.json's content), which
    changes with every parameter, option or design that the code is rendered from."""
    return desc.sha256[:16]


def _y_doc(kind: str | None) -> list[str]:
    if kind is None:
        states = ", ".join(f"{n}(3) {u}" for n, u in facts.PLANT_STATES)
        return [f"y[{facts.N_X}]:  {states}   the measured plant state (2.2)"]
    if kind == "combined":
        return ["y[6]:   x_1t(3) m, x_1p(3) m   measured tip and piezotube positions (5.8)"]
    return ["y[3]:   x_1p(3) m   measured piezotube position (5.12)"]


def sources(desc: Description) -> dict[str, str]:
    """The firmware controller library of one scenario as ``{file name: text}``."""
    j = desc.json()
    fw, it = j["firmware"], j["firmware"]["internal"]
    kind, controller, scenario = j["observer"], j["controller"], j["scenario"]
    opts = j["options"]
    Ts = fw["Ts"]
    s_m = UNITS["m"][1]
    n_y, n_o = len(fw["y_index"]), len(fw["xhat_units"])
    law, obs = np.array(it["law"]), (np.array(it["obs"]) if it["obs"] is not None else None)
    p = c_name(scenario)
    env = environment()
    files = {}
    for real, suffix in (("double", ""), ("float", "_f32")):
        q = p + suffix
        lit = lambda x: c_literal(x, real)  # noqa: E731
        if kind:
            names = [f"ctx->xhat[{k}]" for k in range(n_o)] + [f"ctx->u_prev[{k}]" for k in range(3)] + \
                [f"ctx->y_prev[{k}]" for k in range(n_y)] + [f"dy[{k}]" for k in range(n_y)]
            obs_rows = _rows(obs, names, real)
            law_rows = _rows(law, [f"xn[{k}]" for k in range(n_o)] + [f"ri[{k}]" for k in range(6)], real)
            states = j["observer_states"]
            tip_x, piezo_x = 3 * states.index("xhat_1t"), 3 * states.index("xhat_1p")
            pos = "xn"
        else:
            obs_rows = []
            law_rows = _rows(law, [f"yi[{k}]" for k in range(n_y)] + [f"ri[{k}]" for k in range(6)] + ["f_ts"], real)
            tip_x, piezo_x, pos = 0, 6, "yi"
        ctx = dict(
            banner=banner(j), scenario=scenario, controller=controller, observer=kind, real=real,
            q=q, Q=q.upper(), file_suffix=suffix, q_header=f"{p}_ctrl{suffix}.h",
            Ts_text=f"{Ts:g}", Ts_lit=lit(Ts), z_b_text=f"{it['z_b'] * s_m:.5g}", z_b_si=lit(j["z_b"]),
            build=build_id(desc), q_source=f"{p}_ctrl{suffix}.c",
            n_y=n_y, n_o=n_o, y_index=fw["y_index"], y_doc=_y_doc(kind), obs_states=observer_state_doc(j["observer_states"]),
            ctx_reals=(n_o + n_y + 6) if kind else 6,
            stack_reals=(2 * n_y + n_o + 9) if kind else (n_y + 13),
            u_max=[lit(x) for x in j["parameters"]["firmware"]["u_max"]],
            zero=lit(0.0), one=lit(1.0),
            y_in=[lit(1 / s) for s in it["y_scale"]], ref_in=[lit(1 / s) for s in it["ref_scale"]],
            xhat_in=[lit(1 / s) for s in it["xhat_scale"]],
            obs_rows=obs_rows, law_rows=law_rows, law_eq=_LAW_EQ.get(controller, ""),
            z_b=lit(it["z_b"]), c8=lit(it["c8"]), c2=lit(it["c2"]),
            contact_gap=lit(opts["contact_gap"] / s_m), state_bound=lit(opts["state_bound"] / s_m),
            uses_force=fw["uses_force"],
            pos=pos, tip_x=tip_x, tip_z=tip_x + 2, piezo_x=piezo_x, **state_rows(),
            ctrl_status=status_rows(facts.CtrlStatus, which="estimated" if kind else "measured",
                                    contact_gap=f"{opts['contact_gap']:g}", state_bound=f"{opts['state_bound']:g}",
                                    estimate=", or a non-finite estimate" if kind else ""),
        )
        files[f"{p}_ctrl{suffix}.h"] = env.get_template("ctrl.h.j2").render(**ctx)
        files[f"{p}_ctrl{suffix}.c"] = env.get_template("ctrl.c.j2").render(**ctx)
    return files
