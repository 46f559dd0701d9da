/* Bare-metal example: the float32 controller of scenario 'nonlinear' in a fixed-rate loop.
 *
 * A real firmware calls nonlinear_f32_step from the ADC-complete (or timer) interrupt at
 * NONLINEAR_F32_CTRL_TS; here the loop runs as fast as it can on a stand-in measurement, a
 * tip 3 nm off in x, y, z that decays while the controller acts, and prints each status. */
#include "nonlinear_ctrl_f32.h"
#include "semihost.h"

static nonlinear_f32_ctx ctrl; /* the caller owns the controller memory */
static nonlinear_f32_real y[NONLINEAR_F32_CTRL_NY], ref[NONLINEAR_F32_CTRL_NREF], u[NONLINEAR_F32_CTRL_NU]; /* SI, zero */

int main(void) {
  int k, i, status, saturated = 0;
  nonlinear_f32_init(&ctrl, 0); /* state feedback: no estimate to seed */
  for (k = 0; k < 100; ++k) {
    for (i = 0; i < 3; ++i) {
      y[i] = 3e-9f / (float)(1 + k);        /* x_t, m */
      y[6 + i] = y[i] + 1e-10f;             /* x_p, m: 1e-8 N of cantilever force */
    }
    status = nonlinear_f32_step(&ctrl, y, ref, u);
    if (status == NONLINEAR_F32_CTRL_SATURATED) ++saturated;
    else if (status != NONLINEAR_F32_CTRL_OK) {
      sh_write0("unexpected status\n");
      return 1;
    }
  }
  y[0] = 0.0f / 0.0f; /* a broken sample: the controller holds its last output */
  status = nonlinear_f32_step(&ctrl, y, ref, u);
  sh_write0(status == NONLINEAR_F32_CTRL_NONFINITE_INPUT ? "non-finite sample held\n" : "non-finite sample missed\n");
  sh_write0("steps saturated: ");
  sh_put_uint((unsigned long)saturated);
  sh_write0("\n");
  return status == NONLINEAR_F32_CTRL_NONFINITE_INPUT ? 0 : 1;
}
