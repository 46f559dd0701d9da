"""Checks of the firmware controller library: compilers, symbols, Cortex-M4 build and
qemu run, host closed loop. ``tests/test_firmware.py`` asserts on what these functions
return; ``python -m afmgen.tools.fwcheck`` (``make firmware``) prints the per-scenario table.

Each function runs the tools in a folder it is given and returns numbers; a missing tool
raises :class:`ToolMissing` naming it (the tests fail with that reason).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afmgen.codegen.ctrl import sources as ctrl_sources
from afmgen.codegen.render import c_name
from afmgen.design.description import describe
from afmgen.design.firmware import ONE_MEGAHERTZ, largest_stable_Ts, spectral_radius
from afmgen.modelfile.facts import CtrlStatus
from afmgen.modelfile.schema import with_changes
from afmgen.errors import AfmgenError
from afmgen.paths import GENERATED_DIR, REPO_ROOT

WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wdouble-promotion", "-Wfloat-conversion"]
ARM = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
QEMU = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
        "-semihosting-config", "enable=on,target=native", "-icount", "shift=0"]


@dataclass(frozen=True)
class Paths:
    """Where the checks find their inputs."""

    generated: Path  # the generated tree whose firmware library is checked (one folder per scenario)
    harness: Path  # the C harnesses: fw_closed_loop.c, fw_vectors.c, fw_prefix.h
    example: Path  # the bare-metal example: linker script, startup, semihosting


CHECKOUT = Paths(GENERATED_DIR, REPO_ROOT / "tests" / "c", REPO_ROOT / "examples" / "firmware")  # this repository's
EXAMPLE_DIR, HARNESS_DIR = CHECKOUT.example, CHECKOUT.harness
PRECISIONS = {"double": "", "float": "_f32"}
# functions of C99 <math.h> (the only library the controller may call)
MATH = set("""acos asin atan atan2 cos sin tan acosh asinh atanh cosh sinh tanh exp exp2 expm1 frexp ilogb
ldexp log log10 log1p log2 logb modf scalbn scalbln cbrt fabs hypot pow sqrt erf erfc lgamma tgamma ceil
floor nearbyint rint lrint llrint round lround llround trunc fmod remainder remquo copysign nan nextafter
nexttoward fdim fmax fmin fma""".split())
MATH |= {f + "f" for f in MATH}


class ToolMissing(AfmgenError):
    exit_code = 4


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise ToolMissing(f"{name} is not installed (make firmware installs it from Debian's packages)")
    return path


def _run(cmd: list[str], cwd: Path | None = None, timeout: float = 600) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise AfmgenError(f"{' '.join(map(str, cmd[:3]))} ...: exit {r.returncode}: {(r.stderr or r.stdout)[-3000:]}")
    return r.stdout + r.stderr


@dataclass(frozen=True)
class Lib:
    """One scenario's firmware library in ``folder``, checked with the harnesses of ``paths``."""

    scenario: str
    p: str
    folder: Path
    paths: Paths = CHECKOUT

    @property
    def P(self) -> str:
        return self.p.upper()

    def source(self, precision: str) -> Path:
        return self.folder / f"{self.p}_ctrl{PRECISIONS[precision]}.c"

    def defines(self) -> list[str]:
        return [f"-DP={self.p}", f"-DPU={self.P}", f'-DCTRL_D="{self.p}_ctrl.h"', f'-DCTRL_F="{self.p}_ctrl_f32.h"',
                f'-DKERNELS_H="{self.p}_kernels.h"', f'-DSIM_H="{self.p}_sim.h"']


def lib(scenario: str, folder: Path | None = None, paths: Paths = CHECKOUT) -> Lib:
    """The library of ``scenario`` in ``folder`` (default: its folder of ``paths.generated``)."""
    return Lib(scenario, c_name(scenario), Path(folder) if folder else paths.generated / scenario, paths)


def compile_object(cc: str, lb: Lib, precision: str, out: Path, extra: list[str] = ()) -> Path:
    """Compile one precision of the library to an object with the strict warning set."""
    obj = out / f"{lb.p}{PRECISIONS[precision]}_{Path(cc).name}.o"
    _run([tool(cc), *WARN, "-O2", *extra, "-c", "-o", str(obj), str(lb.source(precision))])
    return obj


def symbols(obj: Path, nm: str = "nm") -> list[tuple[str, str]]:
    """(type, name) of every symbol of an object file."""
    out = _run([tool(nm), str(obj)])
    rows = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            rows.append((parts[-2], parts[-1]))
    return rows


def undefined(obj: Path, nm: str = "nm") -> set[str]:
    return {n for t, n in symbols(obj, nm) if t == "U"}


def cortex_m4(lb: Lib, out: Path) -> dict[str, dict]:
    """Cross-compile both precisions for the Cortex-M4 (-O2); .text/.data/.bss bytes and
    the undefined symbols of each object."""
    res = {}
    for prec in PRECISIONS:
        obj = compile_object("arm-none-eabi-gcc", lb, prec, out, ARM)
        text, data, bss = (int(v) for v in _run([tool("arm-none-eabi-size"), str(obj)]).splitlines()[1].split()[:3])
        res[prec] = {"text": text, "data": data, "bss": bss, "undefined": sorted(undefined(obj, "arm-none-eabi-nm"))}
    return res


def closed_loop(lb: Lib, out: Path, n_steps: int, u_max, record_every: int, n_dump: int = 0, substeps: int = 1) -> dict:
    """Run tests/c/fw_closed_loop.c: the double plant with the double and the float
    controller in lockstep from Table 3.2, zero reference."""
    exe = out / f"cl_{lb.p}"
    srcs = [lb.folder / f"{lb.p}_ctrl.c", lb.folder / f"{lb.p}_ctrl_f32.c", lb.folder / f"{lb.p}_kernels.c",
            lb.folder / f"{lb.p}_sim.c"]
    _run([tool("gcc"), "-O2", "-std=c99", "-ffp-contract=off", f"-I{lb.folder}", *lb.defines(), "-o", str(exe),
          str(lb.paths.harness / "fw_closed_loop.c"), *map(str, srcs), "-lm"])
    dump = out / f"dump_{lb.p}.txt"
    text = _run([str(exe), str(n_steps), str(substeps), str(record_every), *(repr(float(u)) for u in u_max),
                 str(n_dump), str(dump)])
    rows, summ = [], None
    for line in text.splitlines():
        f = line.split()
        if f[0] == "row":
            rows.append([float(v) for v in f[2:]])
        elif f[0] == "summary":
            summ = f[1:]
    rows = np.array(rows)
    s = [float(v) for v in summ[:8]]
    counts = [int(v) for v in summ[8:]]
    n = len(CtrlStatus)  # steps per status code, double then float
    return {"t": rows[:, 0], "x_t_d": rows[:, 1:4], "x_t_f": rows[:, 4:7], "u_d": rows[:, 7:10], "u_f": rows[:, 10:13],
            "dev": np.array(s[0:3]), "du": s[3], "umax": s[4], "x_t_end": np.array(s[5:8]),
            "status_d": counts[0:n], "status_f": counts[n : 2 * n], "dump": dump}


def variant_tree(model, scenario: str, folder: Path, paths: Paths = CHECKOUT) -> Lib:
    """The firmware sources of a model variant (another Ts, law, eps_h_scale) in folder,
    with the committed plant kernels of the scenario beside them (they do not depend on
    the [firmware] keys), for closed_loop."""
    lb = lib(scenario, folder, paths)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in ctrl_sources(describe(model, scenario)).items():
        (folder / name).write_text(text)
    for ext in ("kernels.c", "kernels.h", "sim.c", "sim.h"):
        shutil.copy(paths.generated / scenario / f"{lb.p}_{ext}", folder / f"{lb.p}_{ext}")
    return lb


MHZ_CHANGES = ONE_MEGAHERTZ  # the 1 MHz option of docs/firmware.md
MHZ_SCENARIOS = ["linear", "nonlinear", "pd", "combined-hgo"]


def one_megahertz(model, out: Path, t_end: float = 2e-3, paths: Paths = CHECKOUT) -> list[dict]:
    """Per scenario of MHZ_SCENARIOS: the 1 MHz option's sampled-loop radius, its closed
    loop on the nonlinear plant (double and float controllers) and the thesis' continuous
    closed loop at the same times: max_axes |e_1| / e_0 at 0.1, 0.5, 1 and 2 ms."""
    from afmgen.run.runtime import simulate  # noqa: PLC0415  (builds: only for the table)

    var = with_changes(model, MHZ_CHANGES, "1 MHz")
    e0 = np.max(np.abs(model.initial.x_t))
    rows = []
    for sc in MHZ_SCENARIOS:
        lb = variant_tree(var, sc, out / f"mhz-{sc}", paths)
        n = int(round(t_end / 1e-6))
        cl = closed_loop(lb, lb.folder, n, u_bound(model, sc), 100, substeps=200)
        dt = model.scenarios[sc].options.dt
        c = simulate(model, sc, t_end=t_end, dt=dt, record_every=int(round(1e-6 / dt)))
        at = {}
        for t in (1e-4, 5e-4, 1e-3, 2e-3):
            i, j = int(np.argmin(abs(cl["t"] - t))), int(np.argmin(abs(c.t - t)))
            at[t] = {"1MHz": float(np.max(np.abs(cl["x_t_d"][i])) / e0), "thesis": float(np.max(np.abs(c.x_t[j])) / e0)}
        rows.append({"scenario": sc, "radius_1us": spectral_radius(describe(var, sc), 1e-6),
                     "radius_1us_float": spectral_radius(describe(var, sc), 1e-6, np.float32),
                     "tip_dev_pct": (100 * cl["dev"] / e0).tolist(), "error": at, "x_t_end": cl["x_t_end"].tolist(),
                     "peak_u_1MHz": cl["umax"], "peak_u_thesis": float(np.max(np.abs(c.u)))})
    return rows


def vectors_header(dump: Path, u_max, path: Path) -> int:
    """Write the C header of test vectors (y, ref per step, SI) from a closed-loop dump."""
    d = np.atleast_2d(np.loadtxt(dump))
    with open(path, "w") as fh:
        fh.write(f"#define N_VEC {len(d)}\nstatic const double VEC[{len(d)}][{d.shape[1]}] = {{\n")
        for r in d:
            fh.write("  {" + ", ".join(repr(float(x)) for x in r) + "},\n")
        fh.write("};\nstatic const double U_MAX[3] = {" + ", ".join(repr(float(u)) for u in u_max) + "};\n")
    return len(d)


def _vector_sources(lb: Lib, header: Path) -> list[str]:
    return [f"-I{lb.folder}", f"-I{header.parent}", *lb.defines()[:4], f'-DVECTORS="{header.name}"',
            str(lb.paths.harness / "fw_vectors.c"), str(lb.source("double")), str(lb.source("float"))]


def vectors_host(lb: Lib, header: Path, out: Path) -> list[str]:
    exe = out / f"vec_{lb.p}"
    _run([tool("gcc"), "-O2", "-std=c99", "-ffp-contract=off", "-o", str(exe), *_vector_sources(lb, header)])
    return _run([str(exe)]).splitlines()


def vectors_qemu(lb: Lib, header: Path, out: Path) -> tuple[list[str], dict]:
    """The vectors on the emulated Cortex-M4; returns the step lines and the timing
    (instructions per step from qemu -icount: 1 instruction per ns of virtual time,
    read with SysTick and calibrated against a loop of known length)."""
    elf = out / f"vec_{lb.p}.elf"
    ex = lb.paths.example
    _run([tool("arm-none-eabi-gcc"), *ARM, "-O2", "-std=c99", "-ffreestanding", f"-I{ex}",
          "-nostdlib", "-nostartfiles", "-T", str(ex / "mps2_an386.ld"), "-o", str(elf),
          *_vector_sources(lb, header), str(ex / "startup.c"), str(ex / "semihost.c"), "-lgcc"])
    tool(QEMU[0])
    lines = _run([*QEMU, "-kernel", str(elf)], timeout=300).splitlines()
    steps = [l for l in lines if l.startswith("v ")]
    t = [l for l in lines if l.startswith("time ")]
    if not t:
        raise AfmgenError(f"qemu run of {lb.scenario}: no timing line in {lines[-3:]}")
    td, tf, tc, n_cal, n_time = (int(v) for v in t[0].split()[1:])
    per_tick = n_cal / tc  # instructions per SysTick tick
    return steps, {"insn_per_tick": per_tick, "double": td * per_tick / n_time, "float": tf * per_tick / n_time}


def parse_vectors(lines: list[str]) -> dict:
    """Status and u of each step of the vector run (bits decoded)."""
    sd, ud, sf, uf = [], [], [], []
    for l in lines:
        f = l.split()
        sd.append(int(f[2]))
        ud.append([np.frombuffer(bytes.fromhex(h)[::-1], dtype="<f8")[0] for h in f[3:6]])
        sf.append(int(f[6]))
        uf.append([np.frombuffer(bytes.fromhex(h)[::-1], dtype="<f4")[0] for h in f[7:10]])
    return {"status_d": np.array(sd), "u_d": np.array(ud), "status_f": np.array(sf), "u_f": np.array(uf, dtype=float)}


def horizon(model, scenario: str) -> tuple[int, int]:
    """(steps, record_every) of the closed-loop check: 200 us at the thesis' 1e-9 s, or
    1 us at a shorter Ts (the cascade's 2e-13 s), ten recorded rows per microsecond."""
    Ts = model.scenarios[scenario].Ts
    t_end = 2e-4 if Ts >= 1e-9 else 1e-6
    n = int(round(t_end / Ts))
    return n, max(1, int(round(1e-7 / Ts)))


def u_bound(model, scenario: str) -> np.ndarray:
    """u_max of the checks: the thesis' saturation bound for output feedback (the one the
    continuous simulation uses), the model file's [firmware] u_max otherwise."""
    if model.scenarios[scenario].observer:
        from afmgen.run.runtime import saturation_bound  # noqa: PLC0415

        return saturation_bound(model, "zero")
    return np.array(model.firmware.u_max)


def table(model, out: Path, paths: Paths = CHECKOUT) -> list[dict]:
    """Every number of the closing note, per scenario."""
    rows = []
    for sc in model.scenarios:
        lb = lib(sc, paths=paths)
        d = out / sc
        d.mkdir(parents=True, exist_ok=True)
        m4 = cortex_m4(lb, d)
        n, rec = horizon(model, sc)
        u_max = u_bound(model, sc)
        cl = closed_loop(lb, d, n, u_max, rec, n_dump=200)
        hdr = d / "vectors.h"
        vectors_header(cl["dump"], u_max, hdr)
        steps, timing = vectors_qemu(lb, hdr, d)
        v = parse_vectors(steps)
        e0 = np.abs(np.array(model.initial.x_t))
        rows.append({
            "scenario": sc, "Ts": model.scenarios[sc].Ts,
            "m4": {k: {x: m4[k][x] for x in ("text", "data", "bss")} for k in m4},
            "insn_per_step": {k: round(timing[k], 1) for k in ("double", "float")},
            "du_vectors": float(np.max(np.abs(v["u_f"] - v["u_d"])) / np.max(np.abs(v["u_d"]))),
            "du_closed_loop": cl["du"] / cl["umax"],
            "tip_dev_pct": (100 * cl["dev"] / e0).tolist(),
            "largest_stable_Ts": largest_stable_Ts(describe(model, sc), Ts_min=1e-14),
        })
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| scenario | Ts [s] | M4 .text/.data/.bss double | float | instructions/step double | float | "
             "max|u_f-u_d|/max|u| vectors | closed loop | tip deviation x,y,z [% of e0] | largest stable Ts [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m = r["m4"]
        lines.append(
            f"| {r['scenario']} | {r['Ts']:.3g} | {m['double']['text']}/{m['double']['data']}/{m['double']['bss']} | "
            f"{m['float']['text']}/{m['float']['data']}/{m['float']['bss']} | {r['insn_per_step']['double']:.0f} | "
            f"{r['insn_per_step']['float']:.0f} | {r['du_vectors']:.2e} | {r['du_closed_loop']:.2e} | "
            + ", ".join(f"{x:.2g}" for x in r["tip_dev_pct"]) + f" | {r['largest_stable_Ts']:.3g} |")
    return "\n".join(lines) + "\n"


def markdown_mhz(rows: list[dict]) -> str:
    lines = ["1 MHz option (law = dlqr, eps_h_scale = 1000): max_axes |e_1|/e_0, 1 MHz firmware / thesis continuous",
             "", "| scenario | radius at 1 us (double, float) | 0.1 ms | 0.5 ms | 1 ms | 2 ms | float vs double tip [% e0] "
                 "| peak |u| [V] 1 MHz / thesis |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [f"{v['1MHz']:.2g} / {v['thesis']:.2g}" for v in r["error"].values()]
        lines.append(f"| {r['scenario']} | {r['radius_1us']:.5f}, {r['radius_1us_float']:.5f} | " + " | ".join(cells)
                     + f" | {max(r['tip_dev_pct']):.2g} | {r['peak_u_1MHz']:.3g} / {r['peak_u_thesis']:.3g} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`python -m afmgen.tools.fwcheck [--generated DIR] [--harness DIR] [--example DIR] [--out DIR]`:
    the firmware table of `make firmware` (defaults: this repository's folders, out/firmware)."""
    import argparse  # noqa: PLC0415

    from afmgen.modelfile.schema import load_model  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m afmgen.tools.fwcheck", description=main.__doc__.splitlines()[1].strip())
    ap.add_argument("--generated", type=Path, default=CHECKOUT.generated, help="generated tree to check")
    ap.add_argument("--harness", type=Path, default=CHECKOUT.harness, help="folder of the C harnesses")
    ap.add_argument("--example", type=Path, default=CHECKOUT.example, help="folder of the bare-metal example")
    ap.add_argument("--out", type=Path, default=Path("out") / "firmware", help="output folder")
    args = ap.parse_args(argv)
    paths = Paths(args.generated, args.harness, args.example)
    for name, folder in (("--generated", paths.generated), ("--harness", paths.harness), ("--example", paths.example)):
        if not folder.is_dir():
            ap.exit(2, f"fwcheck: {name}: folder {str(folder)!r} does not exist\n")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows = table(load_model(), out, paths)
    (out / "firmware.json").write_text(json.dumps(rows, indent=1) + "\n")
    text = markdown(rows)
    mhz = one_megahertz(load_model(), out, paths=paths)
    (out / "firmware_1mhz.json").write_text(json.dumps(mhz, indent=1) + "\n")
    text += "\n" + markdown_mhz(mhz)
    (out / "firmware.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
