"""Command line: ``afmgen simulate``, ``scan``, ``sweep``, ``generate``, ``fmu``, ``plot``, ``figures``,
``report``, ``verify`` and ``bench``.

Exit codes: 0 success, 2 bad input (one line, no traceback, nothing written),
3 numerical fault during simulation, 4 build failure, 5 a simulation that ran but is
flagged (the amplifier saturated beyond ``[amplifier] max_saturated_fraction``).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from afmgen import __version__
from afmgen.errors import AfmgenError, InputError, SimulationFault


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        self.exit(2, f"afmgen: error: {message}\n")


def _positive(unit: str):
    """An argparse type: a finite number > 0 in ``unit``."""
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number > 0 ({unit}), got {text!r}") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"must be a finite number > 0 ({unit}), got {text!r}")
        return v

    return parse


_seconds = _positive("s")


def _integer(minimum: int):
    """An argparse type: an integer >= ``minimum``."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return v

    return parse


_positive_int, _count = _integer(1), _integer(0)


def _noise(text):
    out = {}
    for part in text.split(","):
        name, eq, value = part.partition("=")
        try:
            sigma = float(value)
        except ValueError:
            sigma = None
        if not eq or not name or sigma is None or not (sigma >= 0 and sigma < float("inf")):
            raise argparse.ArgumentTypeError(f"must be CHANNEL=STD,... with STD a finite number >= 0, got {text!r}")
        out[name.strip()] = sigma
    return out


def _adc(text):
    from afmgen.run.sampled import Adc  # noqa: PLC0415

    bits, comma, rng = text.partition(",")
    try:
        b, r = int(bits), float(rng)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be BITS,RANGE (an integer, a range in m), got {text!r}") from None
    if not comma or not 1 <= b <= 30 or not (r > 0 and r < float("inf")):
        raise argparse.ArgumentTypeError(f"must be BITS,RANGE with BITS in [1, 30] and RANGE a finite number > 0 m, "
                                         f"got {text!r}")
    return Adc(b, r)


def _pair_m(text):
    parts = text.split(",")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be X[,Y], finite numbers > 0 in m, got {text!r}") from None
    if len(vals) not in (1, 2) or not all(v > 0 and v < float("inf") for v in vals):
        raise argparse.ArgumentTypeError(f"must be X[,Y], finite numbers > 0 in m, got {text!r}")
    return (vals[0], vals[-1])


def _pair_px(text):
    parts = text.split(",")
    try:
        vals = [int(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be N[,M], integers >= 2, got {text!r}") from None
    if len(vals) not in (1, 2) or not all(v >= 2 for v in vals):
        raise argparse.ArgumentTypeError(f"must be N[,M], integers >= 2, got {text!r}")
    return (vals[0], vals[-1])


_hz = _positive("Hz")


def _parser() -> argparse.ArgumentParser:
    from afmgen.spec.schema import INTEGRATORS  # noqa: PLC0415

    p = _Parser(prog="afmgen", description="AFM near-optimal control: generate C, simulate, verify.")
    p.add_argument("--version", action="version", version=f"afmgen {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="run a scenario's closed loop in generated C")
    s.add_argument("scenario", help="scenario name from the model file (linear, nonlinear, pd, combined-hgo, cascaded-ehgo)")
    s.add_argument("--model", help="model file (default: models/thesis.toml)")
    s.add_argument("--reference", default="zero", choices=["zero", "raster"], help="reference trajectory")
    s.add_argument("--t-end", type=_seconds, help="simulated time [s]")
    s.add_argument("--dt", type=_seconds, help="fixed step [s]; adaptive integrators: the unit of the rows' spacing")
    s.add_argument("--integrator", choices=list(INTEGRATORS),
                   help="fixed-step (euler, heun, rk4, dopri5, imex) or adaptive (dopri54, etd3, auto) method "
                        "(docs/integrators.md)")
    s.add_argument("--record-every", type=_positive_int, help="record one row every K steps (of --dt)")
    s.add_argument("--rtol", type=float, help="adaptive integrators: relative tolerance, in [1e-13, 1) "
                                              "(default: the scenario's)")
    s.add_argument("--atol", type=float, help="adaptive integrators: absolute tolerance on positions [m], >= 0 "
                                              "(default: rtol * 1e-9 m)")
    s.add_argument("--max-steps", type=_positive_int, help="adaptive integrators: budget of trial steps (default 1e9)")
    s.add_argument("--out", help="write the recorded rows to FILE.npz")
    s.add_argument("--force", action="store_true",
                   help="run even if --dt is beyond the method's stability bound (with --sampled: even if the "
                        "sampled loop is unstable at Ts)")
    s.add_argument("--quiet", action="store_true", help="no summary")
    sd = s.add_argument_group("sampled-data run (the firmware controller at its Ts in the loop; docs/sampled.md)")
    sd.add_argument("--sampled", action="store_true",
                    help="run the generated firmware controller <s>_ctrl.c at [firmware] Ts, zero-order hold")
    sd.add_argument("--float32", action="store_true", help="with --sampled: the float build <s>_ctrl_f32.c")
    sd.add_argument("--delay", type=_count, default=0, metavar="K", help="with --sampled: computation delay, samples")
    sd.add_argument("--noise", type=_noise, metavar="CH=STD,...",
                    help="with --sampled: white measurement noise, standard deviation per measured channel group "
                         "(x_t, x_p in m; v_t, v_p in m/s), e.g. x_t=1e-12,x_p=1e-12")
    sd.add_argument("--seed", type=_count, default=0, help="with --sampled: seed of the noise (default 0)")
    sd.add_argument("--adc", type=_adc, metavar="BITS,RANGE",
                    help="with --sampled: ADC on the position channels, BITS over +-RANGE m, e.g. 16,1e-7")

    b = sub.add_parser("bench", help="benchmark the generated loop against the alternatives")
    b.add_argument("--quick", action="store_true", help="shorter runs, one repeat")
    b.add_argument("--out", default=None,
                   help="folder for results.md and results.json (default: the repository's bench/)")

    r = sub.add_parser("report", help="figures, sweeps and the thesis' claims checked, as DIR/report.md")
    r.add_argument("--model", help="model file (default: models/thesis.toml)")
    r.add_argument("--out", help="output folder (default: ./out, in the current folder)")
    r.add_argument("--quick", action="store_true", help="shorter horizons and coarser sweeps")

    f = sub.add_parser("figures", help="the per-scenario figure groups (raster reference), PNG")
    f.add_argument("--model", help="model file (default: models/thesis.toml)")
    f.add_argument("--out", help="output folder (default: ./out/figures, in the current folder)")
    f.add_argument("--scenario", action="append", dest="scenarios", metavar="S",
                   help="draw only scenario S (repeatable; default: every scenario of the model file)")

    pl = sub.add_parser("plot", help="the standard panels of a saved run (.npz), PNG")
    pl.add_argument("run", metavar="RUN.npz|DIR", help="a run written by `afmgen simulate --out`, or a sweep's folder "
                                                      "(`afmgen sweep --out DIR`: its standard views into DIR/figures)")
    pl.add_argument("--window", metavar="T0,T1", help="show only t in [T0, T1] seconds")
    pl.add_argument("--channels", metavar="LIST",
                    help="comma-separated panels: tip,piezo,error,u,force,estimates (default: all the run has)")
    pl.add_argument("--out", metavar="FILE.png", help="image to write (default: RUN with the suffix .png)")

    v = sub.add_parser("verify", help="check the design's assumptions (Appendices A, B) and the loops' spectra")
    v.add_argument("--model", help="model file (default: models/thesis.toml)")
    v.add_argument("--out", default=None,
                   help="folder for report.md, verify.json, figures (default: ./out/verify, in the current folder)")
    v.add_argument("--grid", type=_positive_int, help="sample points per dimension of the domain search (default: 241 for e, 97 for (e, z_f))")
    v.add_argument("--certify", action="store_true",
                   help="also prove the z-axis bounds by interval branch and bound (or find certified counterexamples)")
    v.add_argument("--strict", action="store_true",
                   help="exit 1 also when a sufficient-only condition fails (default: only necessary ones count)")
    v.add_argument("--expect", metavar="FILE",
                   help="TOML file, allowed_to_fail = [condition ids]: conditions that may fail without exit 1")
    v.add_argument("--quiet", action="store_true", help="no progress, no table")

    g = sub.add_parser("generate", help="write ./generated/<scenario>/ for every scenario")
    g.add_argument("--model", help="model file (default: models/thesis.toml)")
    g.add_argument("--out", default=None, help="output folder (default: ./generated, in the current folder)")
    g.add_argument("--force", action="store_true",
                   help="write a design whose continuous or sampled (firmware Ts) loop is unstable, with a warning in its banners")
    g.add_argument("scenarios", nargs="*", help="scenarios (default: all in the model file)")

    sc = sub.add_parser("scan", help="scan a sample: one raster frame, its image in Gwyddion files (docs/imaging.md)")
    sc.add_argument("scenario", help="scenario name from the model file")
    sc.add_argument("--sample", required=True, metavar="SPEC",
                    help="a built-in (flat, step, lattice, defects, particle, rough, domains; e.g. step:height=3.35e-10), "
                         "a sample file .toml, a Gwyddion .gwy/.gsf, or a .npy height map [m]")
    sc.add_argument("--sample-size", type=_pair_m, metavar="X,Y", help="extent of a .npy height map [m]")
    sc.add_argument("--size", type=_pair_m, required=True, metavar="X[,Y]", help="frame size [m] (Y defaults to X)")
    sc.add_argument("--pixels", type=_pair_px, required=True, metavar="N[,M]", help="pixels per line, lines (M defaults to N)")
    sc.add_argument("--line-rate", type=_hz, required=True, metavar="HZ", help="lines (trace + retrace) per second [Hz]")
    sc.add_argument("--mode", choices=["gap", "force"], default="gap",
                    help="gap: z follows the surface (an ideal gap sensor); force: a PI loop holds the force ([scan])")
    sc.add_argument("--model", help="model file (default: models/thesis.toml)")
    sc.add_argument("--dt", type=_seconds, help="largest integrator step [s] (default: the scenario's)")
    sc.add_argument("--force", action="store_true", help="run even if --dt is beyond the method's stability bound")
    sc.add_argument("--out", default=None, help="output folder (default: ./out/scan, in the current folder)")

    fm = sub.add_parser("fmu", help="write an FMI 2.0 Co-Simulation FMU of a scenario's controller, plant or closed loop")
    fm.add_argument("scenario", help="scenario name from the model file")
    fm.add_argument("--kind", required=True, help="controller (firmware library), plant (2.2) with (2.4), or closed-loop")
    fm.add_argument("--model", help="model file (default: models/thesis.toml)")
    fm.add_argument("--float32", action="store_true", help="controller: the float library <s>_ctrl_f32.c")
    fm.add_argument("--force", action="store_true",
                    help="export a design whose continuous or (controller) sampled loop is unstable, with a warning in its description")
    fm.add_argument("--out", default=None, help="output folder (default: ./out/fmu, in the current folder)")
    sw = sub.add_parser("sweep", help="run a scenario's loop over a grid or a Monte Carlo sample of parameters (docs/sweep.md)")
    sw.add_argument("file", metavar="FILE.toml", help="sweep file: scenarios, parameters, run settings, metrics")
    sw.add_argument("--out", required=True, metavar="DIR",
                    help="folder for sweep.zarr (the dataset), sweep.csv and figures/")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on the dask.distributed scheduler at ADDRESS, or local:N for a LocalCluster of N "
                         "workers (default: a process pool over every core, no cluster)")
    sw.add_argument("--resume", action="store_true", help="complete the sweep stored in DIR: run only the missing runs")
    sw.add_argument("--plot", action="store_true", help="also draw the standard views into DIR/figures")
    sw.add_argument("--workers", type=_positive_int, help="local default only: worker processes (default: every core)")
    return p


def _sweep(args) -> int:
    from afmgen.sweep.engine import run_sweep, status_counts  # noqa: PLC0415
    from afmgen.sweep.spec import load_sweep  # noqa: PLC0415
    from afmgen.sweep.store import CSV, STORE, check_resumable, load  # noqa: PLC0415

    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers: applies to the local default only (a cluster has its own workers)")
    sweep = load_sweep(args.file)  # every point validated before anything is written
    out = _out_folder(args.out)
    if (out / STORE).exists():
        check_resumable(sweep, out, args.resume)
    try:
        done = run_sweep(sweep, out, scheduler=args.scheduler, resume=args.resume, progress=sys.stderr.isatty(),
                         workers=args.workers)
    except KeyboardInterrupt:
        if (out / STORE).exists():
            n = int(load(out)["done"].sum())
            print(f"afmgen: interrupted: {n} of {sweep.size} runs stored in {out / STORE}; "
                  f"complete it with --resume", file=sys.stderr)
        raise
    ds = load(out)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(status_counts(ds).items()))
    print(f"sweep {sweep.name}: {sweep.size} runs ({done.written} now, {done.already} stored before) in "
          f"{done.wall_s:.1f} s: {counts}")
    for kind, message in sorted(done.messages.items()):
        print(f"  first {kind}: {message}")
    print(f"wrote {out / STORE} and {out / CSV}")
    if args.plot:
        from afmgen.sweep.plot import figures  # noqa: PLC0415

        for path in figures(ds, out):
            print(f"wrote {path}")
    return 0


def _simulate(args) -> int:
    from afmgen.spec import load_model  # noqa: PLC0415
    from afmgen.run.runtime import check_out_path, simulate, summary, write_npz  # noqa: PLC0415

    if args.out is not None:
        _check_file_out(args.out)
        check_out_path(args.out)
        _check_writable(Path(args.out).parent, "--out")
    sampled_only = {"--float32": args.float32, "--delay": args.delay, "--noise": args.noise,
                    "--seed": args.seed, "--adc": args.adc}
    if not args.sampled:
        for name, value in sampled_only.items():
            if value:
                raise InputError(f"{name}: applies to a sampled-data run only (add --sampled)")
    elif args.integrator is not None:
        raise InputError("--integrator: not used with --sampled (the plant is integrated by RK4 between samples)")
    else:
        for name, value in (("--rtol", args.rtol), ("--atol", args.atol), ("--max-steps", args.max_steps)):
            if value is not None:
                raise InputError(f"{name}: not used with --sampled (the plant is integrated by RK4 between samples)")
    model = load_model(args.model)
    try:
        if args.sampled:
            from afmgen.run.sampled import simulate_sampled  # noqa: PLC0415

            res = simulate_sampled(model, args.scenario, reference=args.reference, t_end=args.t_end, dt=args.dt,
                                   float32=args.float32, delay=args.delay, noise=args.noise, adc=args.adc,
                                   seed=args.seed, record_every=args.record_every, progress=sys.stderr.isatty(),
                                   force=args.force)
        else:
            res = simulate(
                model,
                args.scenario,
                reference=args.reference,
                t_end=args.t_end,
                dt=args.dt,
                integrator=args.integrator,
                record_every=args.record_every,
                progress=sys.stderr.isatty(),
                force=args.force,
                rtol=args.rtol,
                atol=args.atol,
                max_steps=args.max_steps,
            )
    except SimulationFault as fault:
        if args.out is not None and fault.result is not None:
            write_npz(fault.result, args.out)  # rows up to the fault, meta.truncated = true
        raise
    if args.out is not None:
        write_npz(res, args.out)
    if not args.quiet:
        print(summary(res))
    for flag in res.meta["flags"]:
        print(f"afmgen: flagged: {flag}", file=sys.stderr)
    return 5 if res.meta["flags"] else 0


def _generate(args) -> int:
    from afmgen.codegen import generate, write_tree  # noqa: PLC0415
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.design.safety import refuse  # noqa: PLC0415
    from afmgen.run.build import checked  # noqa: PLC0415
    from afmgen.spec import load_model  # noqa: PLC0415

    out = _out_folder(args.out, DEFAULT_OUT["generate"])
    model = load_model(args.model)
    names = args.scenarios or list(model.scenarios)
    for n in names:
        model.scenario(n)  # InputError naming the known scenarios
    # Stability of every scenario first (numbers from the derived-results cache), then
    # everything generated, before anything is written.
    warnings = {n: refuse(checked(describe(model, n)), "generate", args.force) for n in names}
    trees = {n: generate(model, n, force=args.force) for n in names}
    for n, files in trees.items():
        write_tree(files, out / n)
        print(f"generated {out.name}/{n}/ ({len(files)} files)")
        if warnings[n]:
            print(f"afmgen: {n}: {warnings[n]}", file=sys.stderr)
    return 0


def _scan(args) -> int:
    from afmgen.imaging import parse_spec, scan  # noqa: PLC0415
    from afmgen.imaging.export import summary, write  # noqa: PLC0415
    from afmgen.imaging.scan import plan  # noqa: PLC0415
    from afmgen.spec import load_model  # noqa: PLC0415

    out = _out_folder(args.out, DEFAULT_OUT["scan"])  # before any work
    model = load_model(args.model)
    model.scenario(args.scenario)
    sample = parse_spec(args.sample, args.sample_size)
    plan(model, args.scenario, sample, args.size, args.pixels, args.line_rate, args.mode, args.dt)  # checks, cheap
    frame = scan(model, args.scenario, sample, args.size, args.pixels, args.line_rate, args.mode, dt=args.dt,
                 progress=sys.stderr.isatty(), force=args.force)
    write(frame, _make_folder(out))
    print(summary(frame))
    print(f"wrote {out}/scan.gwy, scan_*.gsf, scan.npz, scan.png")
    return 0


def _fmu(args) -> int:
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.fmu import check_kind, export, write  # noqa: PLC0415
    from afmgen.spec import load_model  # noqa: PLC0415

    check_kind(args.kind, args.float32)
    out = _out_folder(args.out, DEFAULT_OUT["fmu"])  # before the design and the build
    model = load_model(args.model)
    fmu = export(describe(model, args.scenario), args.kind, float32=args.float32, force=args.force)
    path = write(fmu, _make_folder(out))
    print(f"wrote {path} (GUID {fmu.guid})")
    if fmu.warning:
        print(f"afmgen: {args.scenario}: {fmu.warning}", file=sys.stderr)
    return 0


# Default output folders, relative to the current folder (`make generate` runs from the
# repository's top, so it rewrites the committed generated/).
DEFAULT_OUT = {"generate": Path("generated"), "verify": Path("out") / "verify", "report": Path("out"),
               "figures": Path("out") / "figures", "fmu": Path("out") / "fmu", "scan": Path("out") / "scan"}


def _check_writable(folder: Path, flag: str) -> None:
    """InputError unless a file can be created in the existing ``folder``. os.access
    says yes to root everywhere but on a read-only mount, so a folder without any write
    permission bit (chmod a-w) counts as read-only for root too, and a temporary file is
    created and removed to catch what neither shows (/proc, some network mounts)."""
    shown = str(folder)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: folder {shown!r} is not writable")
    mode = folder.stat().st_mode
    if not mode & 0o222:
        raise InputError(f"{flag}: folder {shown!r} is not writable (read-only, mode {mode & 0o777:o})")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".afmgen-write-test-")
    except OSError as exc:
        raise InputError(f"{flag}: folder {shown!r} is not writable ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def _check_file_out(path, flag: str = "--out") -> None:
    """InputError when the folder of the output file ``path`` is a file."""
    parent = Path(path).parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{flag}: cannot write {str(path)!r}: {str(parent)!r} is a file, not a folder")


def _out_folder(path, default: Path | None = None, flag: str = "--out") -> Path:
    """The output folder ``path`` (or ``default`` when it is None), checked before any
    work: a folder, or one that can be created, and writable. A given folder that does
    not exist yet needs its parent to exist; a default folder may need its parents made
    too (``out/`` of ``out/verify``). InputError, one line, otherwise."""
    out = Path(path) if path is not None else default
    shown = f"the default folder {str(out)!r}" if path is None else repr(str(out))
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise InputError(f"{flag}: {shown} is a file, not a folder")
        _check_writable(out, flag)
        return out
    parent = out.parent
    if path is None:  # the nearest existing folder above a default folder
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{flag}: cannot create {shown}: {str(parent)!r} is a file, not a folder")
    if not parent.is_dir():
        raise InputError(f"{flag}: folder {str(parent)!r} does not exist")
    _check_writable(parent, flag)
    return out


def _make_folder(out: Path, flag: str = "--out") -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{flag}: cannot create folder {str(out)!r} ({exc.strerror})") from None
    return out


def _bench(args) -> int:
    from afmgen.tools.bench import BENCH_DIR, main as bench_main  # noqa: PLC0415

    out = _out_folder(args.out, BENCH_DIR)
    bench_main(quick=args.quick, out_dir=_make_folder(out))
    return 0


def _report(args) -> int:
    from afmgen.spec import load_model  # noqa: PLC0415
    from afmgen.report.document import build  # noqa: PLC0415

    out = _out_folder(args.out, DEFAULT_OUT["report"])
    model = load_model(args.model)
    build(model, out, quick=args.quick)
    return 0


def _verify(args) -> int:
    from afmgen.spec import load_model  # noqa: PLC0415
    from afmgen.verify.check import exit_code, read_expect, table, verify, write  # noqa: PLC0415

    out = _out_folder(args.out, DEFAULT_OUT["verify"])  # before the computation (tens of seconds)
    model = load_model(args.model)
    if args.grid is not None and args.grid < 9:
        raise InputError(f"--grid: must be an integer >= 9, got {args.grid}")
    expect = read_expect(args.expect, model.scenarios) if args.expect is not None else None  # before the computation
    result = verify(model, grid=args.grid, progress=not args.quiet, certify=args.certify)
    path = write(result, out)
    if not args.quiet:
        print(table(result))
        print(f"report: {path}")
    return exit_code(result, strict=args.strict, expect=expect)


def _figures(args) -> int:
    from afmgen.spec import load_model  # noqa: PLC0415
    from afmgen.report.figures import scenario_groups  # noqa: PLC0415
    from afmgen.run.runtime import simulate  # noqa: PLC0415

    out = _out_folder(args.out, DEFAULT_OUT["figures"])
    model = load_model(args.model)
    names = list(dict.fromkeys(args.scenarios or model.scenarios))
    for n in names:
        if n not in model.scenarios:
            raise InputError(f"--scenario: must be one of {', '.join(model.scenarios)}, got {n!r}")
    _make_folder(out)
    for sc in names:
        files = scenario_groups(model, simulate(model, sc, reference="raster"), out)
        print(f"{sc}: {len(files)} figures in {out}/")
    return 0


def _plot(args) -> int:
    from afmgen.report.plot import check_plot_out, default_out, plot  # noqa: PLC0415

    if Path(args.run).is_dir():  # a sweep's folder
        from afmgen.sweep.plot import figures  # noqa: PLC0415
        from afmgen.sweep.store import load  # noqa: PLC0415

        for name, value in (("--window", args.window), ("--channels", args.channels), ("--out", args.out)):
            if value is not None:
                raise InputError(f"{name}: applies to a saved run, not to a sweep's folder")
        ds = load(args.run)
        _check_writable(Path(args.run), "RUN")
        for path in figures(ds, args.run):
            print(f"wrote {path}")
        return 0

    out = default_out(args.run) if args.out is None else args.out
    _check_file_out(out)
    out = check_plot_out(out)
    _check_writable(Path(out).parent, "--out")
    path = plot(args.run, window=args.window, channels=args.channels, out=args.out)
    print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        commands = {"simulate": _simulate, "generate": _generate, "bench": _bench, "report": _report, "figures": _figures,
                    "verify": _verify, "plot": _plot, "fmu": _fmu, "scan": _scan, "sweep": _sweep}
        return commands[args.command](args)
    except AfmgenError as exc:
        print(f"afmgen: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("afmgen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
