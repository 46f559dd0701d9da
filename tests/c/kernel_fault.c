/* A failing CasADi kernel reaches the caller of the generated loop as KERNEL_ERROR.
 *
 * Build (tests/test_safety.py does this): <p>_sim.c compiled with
 *   -D<p>_rhs=failing_rhs -D<p>_rhs_explicit=failing_rhs_explicit -D<p>_control=failing_control
 * so that it calls the wrappers below, which pass each call on to the real kernel of
 * <p>_kernels.c until their budget of calls is used up and then return 1. This file and
 * <p>_kernels.c are compiled without those renames, with -DSIM_HEADER='"<p>_sim.h"'
 * -DKERNELS_HEADER='"<p>_kernels.h"' -DP=<p> -DPU=<P>.
 *
 * Checked for every integrator: a kernel failing inside a step stops the loop with
 * KERNEL_ERROR, the steps before it counted and x_final bit for bit the state the failed
 * step started from; a failing control kernel while recording stops it the same way,
 * without counting the row; the eval functions return KERNEL_ERROR. Exit code 0 if all
 * hold, else the number of the failed check. */
#include SIM_HEADER
#include KERNELS_HEADER

#include <stdio.h>
#include <string.h>

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define FN(name) CAT(P, name)
#define UP(name) CAT(PU, name)

#include "sim_call.h"

#define KERNEL_ARGS const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem

int failing_rhs(KERNEL_ARGS);
int failing_rhs_explicit(KERNEL_ARGS);
int failing_control(KERNEL_ARGS);

static long calls_rhs, budget_rhs = -1, calls_ctrl, budget_ctrl = -1; /* budget -1: never fail */

static int spend(long* calls, long* budget) {
  ++*calls;
  if (*budget < 0) return 0;
  if (*budget == 0) return 1;
  --*budget;
  return 0;
}

int failing_rhs(KERNEL_ARGS) { return spend(&calls_rhs, &budget_rhs) ? 1 : FN(_rhs)(arg, res, iw, w, mem); }
int failing_rhs_explicit(KERNEL_ARGS) {
  return spend(&calls_rhs, &budget_rhs) ? 1 : FN(_rhs_explicit)(arg, res, iw, w, mem);
}
int failing_control(KERNEL_ARGS) { return spend(&calls_ctrl, &budget_ctrl) ? 1 : FN(_control)(arg, res, iw, w, mem); }

int main(void) {
  static double x1[UP(_SIM_NW)], xf[UP(_SIM_NW)], rt[8], rx[8 * UP(_SIM_NW)], ru[8 * UP(_SIM_NU)], rf[8];
  const double limits[UP(_SIM_NLIMITS)] = {[UP(_SIM_LIMIT_CONTACT_GAP)] = UP(_SIM_CONTACT_GAP),
                                          [UP(_SIM_LIMIT_STATE_BOUND)] = UP(_SIM_STATE_BOUND)};
  const double dt = 1e-3 * UP(_SIM_DT); /* one step of every method stays finite, even euler on the cascade */
  long long rows, steps;
  long per_step;
  int m, status;

  for (m = 0; m < UP(_SIM_NFIXED); ++m) {
    /* one good step, not recorded: the state after it and the kernel calls it takes */
    budget_rhs = budget_ctrl = -1;
    calls_rhs = 0;
    status = sim_fixed(FN(_x0), 0, dt, 1, m, 1, FN(_p_raster), limits, rt, rx, ru, rf, 0, &rows, x1, &steps);
    if (status != UP(_SIM_OK) || steps != 1) return 1;
    per_step = calls_rhs;
    if (per_step < 1) return 2;

    /* the last kernel call of the second step fails */
    budget_rhs = 2 * per_step - 1;
    status = sim_fixed(FN(_x0), 0, dt, 5, m, 1, FN(_p_raster), limits, rt, rx, ru, rf, 0, &rows, xf, &steps);
    if (status != UP(_SIM_KERNEL_ERROR)) return 3;
    if (steps != 1 || rows != 0 || memcmp(xf, x1, sizeof x1) != 0) return 4;

    /* the first kernel call fails: no step taken, x_final = x0 */
    budget_rhs = 0;
    status = sim_fixed(FN(_x0), 0, dt, 5, m, 1, FN(_p_raster), limits, rt, rx, ru, rf, 0, &rows, xf, &steps);
    if (status != UP(_SIM_KERNEL_ERROR) || steps != 0 || memcmp(xf, FN(_x0), sizeof xf) != 0) return 5;

    /* recording: the control kernel fails on the row after the first step */
    budget_rhs = -1;
    budget_ctrl = 1;
    status = sim_fixed(FN(_x0), 0, dt, 5, m, 1, FN(_p_raster), limits, rt, rx, ru, rf, 8, &rows, xf, &steps);
    if (status != UP(_SIM_KERNEL_ERROR) || steps != 1 || rows != 1 || memcmp(xf, x1, sizeof x1) != 0) return 6;
  }

  budget_rhs = budget_ctrl = 0;
  if (FN(_eval_rhs)(0.0, FN(_x0), FN(_p_raster), xf) != UP(_SIM_KERNEL_ERROR)) return 7;
  if (FN(_eval_control)(0.0, FN(_x0), FN(_p_raster), ru) != UP(_SIM_KERNEL_ERROR)) return 8;
  budget_rhs = budget_ctrl = -1;
  if (FN(_eval_rhs)(0.0, FN(_x0), FN(_p_raster), xf) != UP(_SIM_OK)) return 9;
  if (FN(_eval_control)(0.0, FN(_x0), FN(_p_raster), ru) != UP(_SIM_OK)) return 10;
  printf("kernel faults reported for %d integrators\n", UP(_SIM_NFIXED));
  return 0;
}
