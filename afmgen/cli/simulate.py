"""``afmgen simulate``: a scenario's closed loop in generated C, continuous or with the
firmware controller sampled in the loop (``--sampled``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from afmgen.cli.common import MODEL, OUT, SCENARIO, Command, check_file_out, check_writable, count, positive_int, seconds
from afmgen.errors import InputError, SimulationFault
from afmgen.modelfile.facts import ADAPTIVE, FIXED_STEP, INTEGRATOR_NAMES

FLAGGED = 5  # exit code of a run that completed but is one no instrument could make
# RK4 integrates the plant between the samples of a sampled-data run
NOT_SAMPLED = "not used with --sampled (the plant is integrated by RK4 between samples)"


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
    from afmgen.run.firmware_loop import Adc  # noqa: PLC0415

    bits, comma, rng = text.partition(",")
    try:
        b, r = int(bits), float(rng)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be BITS,RANGE (an integer, a range in m), got {text!r}") from None
    if not comma or not 1 <= b <= 30 or not (r > 0 and r < float("inf")):
        raise argparse.ArgumentTypeError(f"must be BITS,RANGE with BITS in [1, 30] and RANGE a finite number > 0 m, "
                                         f"got {text!r}")
    return Adc(b, r)


def add_arguments(s: argparse.ArgumentParser) -> None:
    s.add_argument("--reference", default="zero", choices=["zero", "raster"], help="reference trajectory")
    s.add_argument("--t-end", type=seconds, help="simulated time [s]")
    s.add_argument("--dt", type=seconds, help="fixed step [s]; adaptive integrators: the unit of the rows' spacing")
    s.add_argument("--integrator", choices=list(INTEGRATOR_NAMES),
                   help=f"fixed-step ({', '.join(FIXED_STEP)}) or adaptive ({', '.join(ADAPTIVE)}) method "
                        "(docs/integrators.md)")
    s.add_argument("--record-every", type=positive_int, help="record one row every K steps (of --dt)")
    s.add_argument("--rtol", type=float, help="adaptive integrators: relative tolerance, in [1e-13, 1) "
                                              "(default: the scenario's)")
    s.add_argument("--atol", type=float, help="adaptive integrators: absolute tolerance on positions [m], >= 0 "
                                              "(default: rtol * 1e-9 m)")
    s.add_argument("--max-steps", type=positive_int, help="adaptive integrators: budget of trial steps (default 1e9)")
    s.add_argument("--force", action="store_true",
                   help="run even if the design's continuous loop is unstable or --dt is beyond the method's "
                        "stability bound (with --sampled: even if the sampled loop is unstable at Ts)")
    s.add_argument("--quiet", action="store_true", help="no summary (the line naming the --out file stays)")
    sd = s.add_argument_group("sampled-data run (the firmware controller at its Ts in the loop; docs/sampled.md)")
    sd.add_argument("--sampled", action="store_true",
                    help="run the generated firmware controller <s>_ctrl.c at [firmware] Ts, zero-order hold")
    sd.add_argument("--float32", action="store_true", help="with --sampled: the float build <s>_ctrl_f32.c")
    sd.add_argument("--delay", type=count, default=0, metavar="K", help="with --sampled: computation delay, samples")
    sd.add_argument("--noise", type=_noise, metavar="CH=STD,...",
                    help="with --sampled: white measurement noise, standard deviation per measured channel group "
                         "(x_t, x_p in m; v_t, v_p in m/s), e.g. x_t=1e-12,x_p=1e-12")
    sd.add_argument("--seed", type=count, default=0, help="with --sampled: seed of the noise (default 0)")
    sd.add_argument("--adc", type=_adc, metavar="BITS,RANGE",
                    help="with --sampled: ADC on the position channels, BITS over +-RANGE m, e.g. 16,1e-7")


def _check_options(args) -> None:
    """InputError for an option the kind of run (continuous or sampled) does not use."""
    sampled_only = {"--float32": args.float32, "--delay": args.delay, "--noise": args.noise,
                    "--seed": args.seed, "--adc": args.adc}
    if not args.sampled:
        for name, value in sampled_only.items():
            if value:
                raise InputError(f"{name}: applies to a sampled-data run only (add --sampled)")
    elif args.integrator is not None:
        raise InputError(f"--integrator: {NOT_SAMPLED}")
    else:
        for name, value in (("--rtol", args.rtol), ("--atol", args.atol), ("--max-steps", args.max_steps)):
            if value is not None:
                raise InputError(f"{name}: {NOT_SAMPLED}")


def _run_loop(model, args):
    """The run's Result: the sampled-data loop or the continuous one."""
    from afmgen.run.runtime import simulate  # noqa: PLC0415

    progress = sys.stderr.isatty()
    if args.sampled:
        from afmgen.run.firmware_loop import simulate_sampled  # noqa: PLC0415

        return simulate_sampled(model, args.scenario, reference=args.reference, t_end=args.t_end, dt=args.dt,
                                float32=args.float32, delay=args.delay, noise=args.noise, adc=args.adc,
                                seed=args.seed, record_every=args.record_every, progress=progress, force=args.force)
    return simulate(model, args.scenario, reference=args.reference, t_end=args.t_end, dt=args.dt,
                    integrator=args.integrator, record_every=args.record_every, progress=progress, force=args.force,
                    rtol=args.rtol, atol=args.atol, max_steps=args.max_steps)


def run(args) -> int:
    from afmgen.report.summary import summary  # noqa: PLC0415
    from afmgen.run.result import check_out_path, write_npz  # noqa: PLC0415
    from afmgen.modelfile import load_model  # noqa: PLC0415

    if args.out is not None:
        check_file_out(args.out)
        check_out_path(args.out)
        check_writable(Path(args.out).parent, "--out")
    _check_options(args)
    model = load_model(args.model)
    try:
        res = _run_loop(model, args)
    except SimulationFault as fault:
        if args.out is not None and fault.result is not None:
            write_npz(fault.result, args.out)  # rows up to the fault, meta.truncated = true
            print(f"wrote {args.out} ({len(fault.result.t)} rows, up to the fault)")
        raise
    if args.out is not None:
        write_npz(res, args.out)
    if not args.quiet:
        print(summary(res))
    if args.out is not None:
        print(f"wrote {args.out} ({len(res.t)} rows)")
    for flag in res.meta["flags"]:
        print(f"afmgen: flagged: {flag}", file=sys.stderr)
    return FLAGGED if res.meta["flags"] else 0


COMMAND = Command("simulate", "run a scenario's closed loop in generated C", run, add_arguments, parents=(SCENARIO, MODEL, OUT),
                  out="the file FILE.npz to write the recorded rows to (default: none written)")
