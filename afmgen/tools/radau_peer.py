"""The closed loop of a scenario integrated by scipy's ``solve_ivp(method="Radau")``, as
a user's own script would: the peer of `afmgen simulate` in the first-run table of
``make bench`` (afmgen/tools/bench.py), run as its own process so that its imports and
set-up count as they would for a user.

The right-hand side and its Jacobian are the description's CasADi Function ``rhs`` (the
same equations the generated C evaluates) with the run-time parameters fixed, and its
exact CasADi Jacobian; the absolute tolerances are the ones afmgen's adaptive methods use
(``afmgen.run.adaptive.atol_vector``, rtol x 1 nm for positions), the rows those of
`afmgen simulate` (every record_every dt). Prints the wall time of the whole script,
the steps and the final tip position (m)::

    python -m afmgen.tools.radau_peer --scenario combined-hgo --t-end 2e-3 --rtol 1e-6
"""

from __future__ import annotations

import time

T_START = time.perf_counter()

import argparse  # noqa: E402

import casadi as cs  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from afmgen.design.description import describe  # noqa: E402
from afmgen.run.adaptive import LENGTH_SCALE, atol_vector  # noqa: E402
from afmgen.run.runtime import reference_parameters, saturation_bound  # noqa: E402
from afmgen.modelfile import load_model  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afmgen.tools.radau_peer", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="combined-hgo")
    ap.add_argument("--reference", default="zero", choices=["zero", "raster"])
    ap.add_argument("--t-end", type=float, default=2e-3, help="s")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--model", default=None)
    args = ap.parse_args(argv)
    model = load_model(args.model)
    desc = describe(model, args.scenario)
    opts = desc.scenario.options
    # the output-feedback law's bound, as afmgen simulate uses it (from afmgen's cache)
    u_max = saturation_bound(model, args.reference) if desc.scenario.observer else np.full(3, np.inf)
    p = cs.DM(reference_parameters(model, args.reference, u_max))
    t, w = cs.SX.sym("t"), cs.SX.sym("w", desc.loop.n_w)
    f = desc.loop.functions["rhs"](t, w, p)
    rhs = cs.Function("rhs", [t, w], [f])
    jac = cs.Function("rhs_jacobian", [t, w], [cs.densify(cs.jacobian(f, w))])
    atol = atol_vector(desc, args.rtol * LENGTH_SCALE)
    span = opts.record_every * opts.dt
    n_rows = int(round(args.t_end / span)) + 1
    t_eval = np.arange(n_rows) * span
    sol = solve_ivp(lambda t_, w_: np.asarray(rhs(t_, w_)).ravel(), (0.0, t_eval[-1]), desc.x0, method="Radau",
                    t_eval=t_eval, rtol=args.rtol, atol=atol, jac=lambda t_, w_: np.asarray(jac(t_, w_)))
    wall = time.perf_counter() - T_START
    if not sol.success:
        print(f"radau: {sol.message}")
        return 3
    x_t = sol.y[0:3, -1]
    print(f"scipy Radau, {args.scenario}, rtol {args.rtol:g}: {len(sol.t)} rows, {sol.nfev} rhs calls, "
          f"{sol.njev} Jacobians, final x_t = [{', '.join(f'{v:.6e}' for v in x_t)}] m, script wall {wall:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
