"""The Python API in one page: load a model, vary a parameter, describe, simulate, write.

Run it from the repository root with `.venv/bin/python examples/api.py [OUT_DIR]`; it
writes OUT_DIR/nonlinear_raster.npz (default: out/) and prints what it did.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import afmgen


def main(out: Path) -> int:
    model = afmgen.load_model()  # models/thesis.toml, validated and typed
    print(f"model {model.name}: scenarios {', '.join(model.scenarios)}")

    # A validated variant: every changed value is checked against the model schema.
    soft = afmgen.with_changes(model, {("plant", "epsilon"): 0.05}, "epsilon 0.05")

    # The scenario's description: design solved once, loop assembled once.
    desc = afmgen.describe(model, "nonlinear")
    K = desc.law_gains  # u = K [e; z; F_ts], V per SI unit
    print(f"z_b = {desc.z_b:.4e} m, largest |gain| on e_1 = {np.max(np.abs(K[:, 0:3])):.3e} V/m")

    # Simulate 1 ms of the raster scan in generated C; every array is SI.
    res = afmgen.simulate(model, "nonlinear", reference="raster", t_end=1e-3)
    e1_peak = np.max(np.abs(res.e_1[len(res.t) // 2:]), axis=0)  # second half: after settling
    print(f"{len(res.t)} rows; peak |e_1| after 0.5 ms [m]: {', '.join(f'{v:.3e}' for v in e1_peak)}")
    print(f"x reference at the end: {res.x_ref[-1, 0]:.3e} m; peak |u| {np.max(np.abs(res.u)):.3f} V")

    res_soft = afmgen.simulate(soft, "nonlinear", t_end=2e-4)
    print(f"epsilon 0.05: final |e_1,z| {abs(res_soft.e_1[-1, 2]):.3e} m")

    out.mkdir(parents=True, exist_ok=True)
    afmgen.write_npz(res, out / "nonlinear_raster.npz")
    files = afmgen.generate(model, "pd")  # {file name: text}, nothing written
    print(f"generate(pd): {len(files)} files, e.g. {', '.join(sorted(files)[:3])}")
    print(f"wrote {out / 'nonlinear_raster.npz'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out")))
