"""The ensemble target: lane versions of the CasADi kernels and the loop that steps N
trajectories of one scenario in lockstep (``<p>_ensemble.c/.h``).

Input: the C text CasADi printed for the kernels (``<p>_kernels.c``, see
``afmgen.codegen.sim.kernel_sources``). Every kernel the loop needs (rhs, control, f_ts,
reference) is straight-line SX code: locals ``a0, a1, ...``, loads ``aK=arg[i]? arg[i][k] : 0;``,
stores ``if (res[i]!=0) res[i][k]=aJ;``, arithmetic on locals and constants, and the helpers
casadi_sq/fabs/sign/fmax/fmin and floor. ``lane_kernel`` rewrites each statement for
``nl`` trajectories (lanes) on a structure-of-arrays layout: entry k of lane l of input i
at ``in_i[k * nl + l]``, outputs likewise, one loop over the lanes around the statements.
Each entry is read through its own restrict pointer (``in{i}_{k}[l]``, shared inputs as
``in{i}[k]``), so the compiler sees that the lanes do not depend on each other. A
statement is rewritten only by renaming its operands, so every lane evaluates exactly
the floating-point operations of the scalar kernel in the same order; the helpers are
inline selects the compiler can vectorise, with the results of the C99 library functions
the scalar kernels call (docs/ensembles.md). A line of any other form raises CodegenError
naming the kernel and the line: the transform never guesses.

Output: ``{file name: text}`` of ``<p>_ensemble.c/.h``, rendered from
``templates/ensemble.c.j2`` / ``ensemble.h.j2``; plain loops only (a scan loop's kernels
read the surface under the tip, which this loop does not interpolate).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import casadi as cs

from afmgen.codegen.render import environment
from afmgen.errors import CodegenError

# The kernels of the loop, and the inputs every lane shares (the time t: the lanes step
# in lockstep).
KERNELS = ("rhs", "control", "f_ts", "reference")
SHARED_INPUTS = {"rhs": (0,), "control": (0,), "f_ts": (), "reference": (0,)}

# CasADi's helper -> the lane helper defined in templates/ensemble.c.j2 (same results).
HELPERS = {"casadi_sq": "lane_sq", "casadi_fabs": "fabs", "casadi_sign": "lane_sign", "floor": "lane_floor",
           "casadi_fmax": "lane_fmax", "casadi_fmin": "lane_fmin"}

_LOCAL = r"a\d+"
_NUMBER = r"-?(?:\d+\.\d*(?:e[-+]?\d+)?|\d+(?:\.\d*)?e[-+]?\d+)"
_DECL = re.compile(rf"^casadi_real ({_LOCAL}(?:, {_LOCAL})*);$")
_VOID = re.compile(r"^(?:\(void\)\w+;\s*)+$")
_LOAD = re.compile(rf"^({_LOCAL})=arg\[(\d+)\]\? arg\[\2\]\[(\d+)\] : 0;$")
_STORE = re.compile(rf"^if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=({_LOCAL});$")
_ASSIGN = re.compile(rf"^({_LOCAL})=(.+);$")
# the right-hand sides a statement may have, each kept as it is up to renaming
_CONST = re.compile(rf"^{_NUMBER}$")
_BINARY = re.compile(rf"^\(({_LOCAL})([-+*/])({_LOCAL})\)$")
_NEGATE = re.compile(rf"^\(-({_LOCAL})\)$")
_RECIPROCAL = re.compile(rf"^\(1\./({_LOCAL})\)$")
_UNARY = re.compile(rf"^(casadi_sq|casadi_fabs|casadi_sign|floor)\(({_LOCAL})\)$")
_PAIR = re.compile(rf"^(casadi_fmax|casadi_fmin)\(({_LOCAL}),({_LOCAL})\)$")

_SIGNATURE = ("(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)")


@dataclass(frozen=True)
class LaneKernel:
    """One kernel in lane form: ``body`` is its statements rewritten for lane ``l`` of
    ``nl`` (entry k of input i is ``in{i}_{k}[l]``, of a shared input ``in{i}[k]``, of
    output i ``out{i}_{k}[l]``), ``locals`` its declared locals, ``reads`` and ``writes``
    the (input or output, entry) pairs it uses, in order."""

    name: str
    symbol: str
    n_in: int
    n_out: int
    shared: tuple[int, ...]
    locals: tuple[str, ...]
    body: tuple[str, ...]
    reads: tuple[tuple[int, int], ...]
    writes: tuple[tuple[int, int], ...]


def kernel_body(src: str, symbol: str) -> list[str]:
    """The lines of the body of CasADi's kernel behind entry point ``symbol`` in ``src``
    (the entry point forwards to a ``static int casadi_fN``)."""
    m = re.search(rf"^CASADI_SYMBOL_EXPORT int {re.escape(symbol)}{re.escape(_SIGNATURE)}\{{\n"
                  r"  return (casadi_f\d+)\(arg, res, iw, w, mem\);\n\}$", src, re.M)
    if m is None:
        raise CodegenError(f"lanes: no entry point {symbol} forwarding to a casadi_fN in the kernels' C")
    inner = m.group(1)
    d = re.search(rf"^static int {inner}{re.escape(_SIGNATURE)} \{{\n(.*?)^\}}$", src, re.M | re.S)
    if d is None:
        raise CodegenError(f"lanes: {symbol}: no definition of {inner} in the kernels' C")
    return d.group(1).split("\n")


def lane_kernel(name: str, symbol: str, lines: list[str], n_in: int, n_out: int,
                shared: tuple[int, ...] = ()) -> LaneKernel:
    """The lane form of one kernel from the lines of its body; CodegenError on any line
    that is not one of the forms of the module docstring."""
    locals_, body, done = [], [], False
    used = {"in": [], "out": []}

    def fail(line: str, why: str):
        raise CodegenError(f"lanes: {symbol}: cannot rewrite {line.strip()!r} ({why})")

    def entry(kind: str, i: int, k: int, line: str) -> str:
        if i >= (n_in if kind == "in" else n_out):
            fail(line, f"{kind}put {i} of a kernel with {n_in if kind == 'in' else n_out}")
        if kind == "in" and i in shared:
            return f"in{i}[{k}]"
        if (i, k) not in used[kind]:
            used[kind].append((i, k))
        return f"{kind}{i}_{k}[l]"

    for raw in lines:
        line = raw.strip()
        if not line:
            continue
        if done:
            fail(raw, "statement after 'return 0;'")
        if line == "return 0;":
            done = True
        elif _VOID.match(line):
            continue
        elif m := _DECL.match(line):
            locals_ += m.group(1).split(", ")
        elif m := _LOAD.match(line):
            body.append(f"{m.group(1)} = {entry('in', int(m.group(2)), int(m.group(3)), raw)};")
        elif m := _STORE.match(line):
            body.append(f"{entry('out', int(m.group(1)), int(m.group(2)), raw)} = {m.group(3)};")
        elif m := _ASSIGN.match(line):
            target, rhs = m.groups()
            if _CONST.match(rhs) or _BINARY.match(rhs) or _NEGATE.match(rhs) or _RECIPROCAL.match(rhs):
                expr = rhs
            elif u := _UNARY.match(rhs):
                expr = f"{HELPERS[u.group(1)]}({u.group(2)})"
            elif b := _PAIR.match(rhs):
                expr = f"{HELPERS[b.group(1)]}({b.group(2)}, {b.group(3)})"
            else:
                fail(raw, "unsupported expression")
            body.append(f"{target} = {expr};")
        else:
            fail(raw, "unsupported statement")
    if not done:
        raise CodegenError(f"lanes: {symbol}: the body does not end with 'return 0;'")
    names = set(re.findall(rf"\b{_LOCAL}\b", " ".join(body)))
    if not names <= set(locals_):
        raise CodegenError(f"lanes: {symbol}: undeclared locals {', '.join(sorted(names - set(locals_)))}")
    return LaneKernel(name, symbol, n_in, n_out, tuple(shared), tuple(locals_), tuple(body),
                      tuple(sorted(used["in"])), tuple(sorted(used["out"])))


def lane_kernels(kernels_c: str, fns: dict[str, cs.Function]) -> list[LaneKernel]:
    """The lane forms of the loop's kernels (KERNELS) from CasADi's C text ``kernels_c``."""
    out = []
    for name in KERNELS:
        f = fns[name]
        if f.sz_iw() != 0 or not f.is_a("SXFunction"):
            raise CodegenError(f"lanes: {f.name()}: only straight-line SX kernels have a lane form")
        out.append(lane_kernel(name, f.name(), kernel_body(kernels_c, f.name()), f.n_in(), f.n_out(),
                               SHARED_INPUTS[name]))
    return out


TEMPLATES = (("ensemble.h.j2", "{p}_ensemble.h"), ("ensemble.c.j2", "{p}_ensemble.c"))
BLOCK = 32  # lanes per block of the loop: one step of a block stays in the first-level cache


def sources(ctx: dict, fns: dict[str, cs.Function], kernels_c: str) -> dict[str, str]:
    """``{file name: text}`` of ``<p>_ensemble.c/.h`` from the sim templates' context
    ``ctx`` (afmgen.codegen.sim.context), the loop's Functions and the kernels' C text;
    nothing for a scan loop."""
    if ctx["scan"]:
        return {}
    env = environment()
    ens = dict(ctx, lane_kernels=lane_kernels(kernels_c, fns), block=BLOCK,
               n_stages=max(m["stages"] for m in ctx["integrators"] if m["explicit"]))
    return {out.format(p=ctx["p"]): env.get_template(tpl).render(**ens) for tpl, out in TEMPLATES}
