/* libFuzzer harness for one scenario's generated loop (afmgen tests).
 *
 * Build (tests/test_safety.py does this):
 *   clang -fsanitize=fuzzer,address,undefined -DSIM_HEADER='"<p>_sim.h"' -DP=<p> -DPU=<P> \
 *         fuzz_loop.c <p>_sim.c <p>_kernels.c -lm
 *
 * The input bytes are read as doubles: a state w, a time, run-time parameters p, a step
 * dt, a step count (0..8), a recording period, a first step index and a row capacity,
 * so NaN, inf, subnormal and huge values all reach the
 * right-hand side, the control law and the loop. The harness checks the contract: no
 * crash, no sanitizer report, a documented status code (never KERNEL_ERROR: the CasADi
 * kernels of afmgen cannot fail), an unknown integrator id answered
 * with BAD_ARGUMENT, and a non-finite start state answered with the NONFINITE status
 * whenever dt is a valid step; the adaptive loop (DOPRI54) likewise, with a fuzzed
 * tolerance and output spacing and a budget of 200 trial steps.
 */
#include SIM_HEADER

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define FN(name) CAT(P, name)
#define UP(name) CAT(PU, name)

#include "sim_call.h"

static double take(const uint8_t** data, size_t* size) {
  double v = 0.0;
  if (*size >= sizeof v) {
    memcpy(&v, *data, sizeof v);
    *data += sizeof v;
    *size -= sizeof v;
  }
  return v;
}

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  double w[UP(_SIM_NW)], out[UP(_SIM_NW)], u[UP(_SIM_NU)], p[UP(_SIM_NP)], xf[UP(_SIM_NW)];
  double rt[8], rx[8 * UP(_SIM_NW)], ru[8 * UP(_SIM_NU)], rf[8];
  const double limits[UP(_SIM_NLIMITS)] = {[UP(_SIM_LIMIT_CONTACT_GAP)] = UP(_SIM_CONTACT_GAP),
                                          [UP(_SIM_LIMIT_STATE_BOUND)] = UP(_SIM_STATE_BOUND)};
  long long rows, steps, n;
  double t, dt;
  int i, status, finite = 1;

  for (i = 0; i < UP(_SIM_NW); ++i) {
    w[i] = take(&data, &size);
    if (!isfinite(w[i])) finite = 0;
  }
  t = take(&data, &size);
  for (i = 0; i < UP(_SIM_NP); ++i) p[i] = take(&data, &size);
  dt = take(&data, &size);
  n = size > 0 ? (long long)(data[0] % 9) : 1;
  {
    /* recording period, first step index and row capacity from the input too, so the
     * decimation, the last-good-row and the row-capacity branches are reached */
    long long record_every = size > 1 ? 1 + data[1] % 4 : 1;
    long long step0 = size > 2 ? (long long)(data[2] % 3) * 1000000LL : 0;
    long long max_rows = size > 3 ? data[3] % 9 : 8;
    /* every integrator id, and the ids just outside the range */
    for (i = -1; i <= UP(_SIM_NFIXED); ++i) {
      int known = i >= 0 && i < UP(_SIM_NFIXED);
      status = sim_fixed(w, step0, dt, n, i, record_every, p, limits, rt, rx, ru, rf, max_rows, &rows, xf, &steps);
      if (status < UP(_SIM_OK) || status >= UP(_SIM_NSTATUS) || status == UP(_SIM_KERNEL_ERROR)) abort();
      if (!known && status != UP(_SIM_BAD_ARGUMENT)) abort();
      if (known && !finite && dt > 0.0 && isfinite(dt) && status != UP(_SIM_NONFINITE)) abort();
      if (rows < 0 || rows > max_rows || steps < 0 || steps > n) abort();
    }
  }

  {
    /* the adaptive loop (DOPRI54; ETD3 needs its tables): fuzzed start, output times from
     * dt, tolerance from t, a small step budget; a documented status, rows within capacity */
    double t_out[3], ctl[UP(_SIM_NCTL)] = {0.0}, atol[UP(_SIM_NW)], peaks[UP(_SIM_NPEAKS)];
    long long counts[UP(_SIM_NCOUNTS)], sat[UP(_SIM_NSAT)];
    double rtol = fabs(t) < 1.0 && fabs(t) > 0.0 ? fabs(t) : 1e-6;
    double span = dt > 0.0 && isfinite(dt) ? dt : 1e-9;
    for (i = 0; i < UP(_SIM_NW); ++i) atol[i] = 1e-12;
    t_out[0] = 0.0;
    t_out[1] = span;
    t_out[2] = 2.0 * span;
    status = sim_dopri54(w, t_out, 3, rtol, atol, 1e-8, 200, p, limits, rt, rx, ru, rf, 3, &rows, xf, ctl, counts, peaks, sat);
    if (status < UP(_SIM_OK) || status >= UP(_SIM_NSTATUS) || status == UP(_SIM_KERNEL_ERROR)) abort();
    if (!finite && status != UP(_SIM_NONFINITE)) abort();
    if (rows < 0 || rows > 3 || counts[UP(_SIM_COUNT_ACCEPTED)] + counts[UP(_SIM_COUNT_REJECTED)] > 200) abort();
  }

  if (FN(_eval_rhs)(t, w, p, out) != UP(_SIM_OK)) abort(); /* the kernels never fail */
  if (FN(_eval_control)(t, w, p, u) != UP(_SIM_OK)) abort();
  return 0;
}
