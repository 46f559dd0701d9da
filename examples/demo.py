"""`make demo`: the main job of afmgen in about a minute and a half on two cores.

1. every scenario of the thesis model on both references (5 ms each): out/<scenario>_<reference>.npz
   and out/summary.md (a scenario without error control, the cascade's rk4, with the spread of its
   numbers over the step halved twice);
2. one scan, the README's: a 64 x 16 pixel frame of the nonlinear loop over a monatomic step,
   into out/scan/;
3. one small sweep, examples/sweep_demo.toml (30 runs), into out/sweep-demo/;
4. the claims table and the figures of chapters 3-5: out/report.md, out/figures/ (the short
   report: 1 ms horizons, two ε).

`make report` (afmgen verify and afmgen report) adds the region of attraction, what the
instrument sees, the robustness sweeps (a 1000-run Monte Carlo) and the imaging section.
Exit code 0, or 1 when a run failed or the report left a scenario out.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import numpy as np

from afmgen import AfmgenError, load_model, simulate, summary, write_npz
from afmgen.cli import main as afmgen
from afmgen.report import analysis as A
from afmgen.report.document import ReportIncomplete, build
from afmgen.run.runtime import REFERENCES

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"
SCAN = ["scan", "nonlinear", "--sample", "step", "--size", "3e-8,1.5e-8", "--pixels", "64,16", "--line-rate", "200",
        "--dt", "1e-8", "--out", str(OUT / "scan")]
SWEEP = ROOT / "examples" / "sweep_demo.toml"


def _spread_block(res, runs) -> str:
    """The summary's numbers of a fixed-step run with their spread over ``runs`` (dt, dt/2, dt/4)."""
    steps = "/".join(f"{h:g}" for h in A.ladder_steps(runs))
    peak = [r.meta["peak_abs_e1"] for r in runs]
    final = [np.abs(r.e_1[-1]) for r in runs]

    def pm(values):
        d = A.spread(values)
        return ("/".join(f"{v * 1e9:.4g}" for v in values[0]) + " nm (± " + "/".join(f"{v * 1e9:.2g}" for v in d)
                + " nm)")

    traj = A.ladder_trajectory_spread(runs)
    return (f"{res.meta['scenario']} runs at a fixed step without error control: its numbers hold to the spread over "
            f"dt = {steps} s (the same run at half and a quarter of the step).\n"
            f"peak abs(e_1) x/y/z: {pm(peak)}; final abs(e_1) x/y/z: {pm(final)}; the trajectory x_t differs by "
            + "; ".join("/".join(f"{v * 100:.2g}" for v in d) + " %" for d in traj)
            + " of its peak between neighbouring steps.\n")


def _simulations(model) -> tuple[list[str], bool]:
    blocks, failed = [], False
    for scenario in model.scenarios:
        for reference in REFERENCES:
            try:
                res = simulate(model, scenario, reference=reference, progress=sys.stderr.isatty())
                name = f"{scenario}_{reference}.npz"
                write_npz(res, OUT / name)
                block = f"## {scenario}, {reference} -> out/{name}\n\n```\n{summary(res)}\n```\n"
                if A.fixed_step(model, scenario):
                    runs = A.step_ladder(model, scenario, reference, model.simulation.t_end,
                                         model.scenario(scenario).options.record_every, base=res)
                    block += "\n" + _spread_block(res, runs)
            except AfmgenError as exc:
                block, failed = f"## {scenario}, {reference}\n\nFAILED ({scenario}, {reference}): {exc}\n", True
            blocks.append(block)
    return blocks, failed


def main() -> int:
    t0 = time.perf_counter()
    say = lambda s: print(f"demo [{time.perf_counter() - t0:5.1f} s]: {s}", file=sys.stderr, flush=True)  # noqa: E731
    model = load_model()
    OUT.mkdir(exist_ok=True)
    say("every scenario on both references, 5 ms each ...")
    blocks, failed = _simulations(model)
    text = f"# afmgen demo: model {model.name} (sha256 {model.sha256[:12]})\n\n" + "\n".join(blocks)
    (OUT / "summary.md").write_text(text)
    print(text)
    say("one scan (64 x 16 pixels over a step) ...")
    failed |= afmgen(SCAN) != 0
    say("one small sweep (examples/sweep_demo.toml, 30 runs) ...")
    shutil.rmtree(OUT / "sweep-demo", ignore_errors=True)  # this demo's own earlier output
    failed |= afmgen(["sweep", str(SWEEP), "--out", str(OUT / "sweep-demo"), "--plot"]) != 0
    say("claims table and figures (out/report.md) ...")
    try:
        report = build(model, OUT, quick=True, full=False)
    except ReportIncomplete as exc:
        report, failed = exc.path, True
    say(f"done: {report.relative_to(ROOT)}, out/summary.md, out/scan/, out/sweep-demo/; "
        "`make report` writes the full report")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
