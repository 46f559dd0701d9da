/* The generated loop's entry points called with their arguments spelled out, for the C
 * harnesses: each fills the structs of <p>_sim.h (P, PU, FN and UP as in the harness). */
#ifndef AFMGEN_TEST_SIM_CALL_H
#define AFMGEN_TEST_SIM_CALL_H

static int sim_fixed(const double* x0, long long step0, double dt, long long n_steps, int integrator,
                     long long record_every, const double* p, const double* limits, double* rt, double* rx,
                     double* ru, double* rf, long long max_rows, long long* rows, double* xf, long long* steps) {
  FN(_problem) in;
  FN(_fixed) opt;
  FN(_rows) out;
  int status;
  in.x0 = x0;
  in.p = p;
  in.limits = limits;
  opt.step0 = step0;
  opt.dt = dt;
  opt.n_steps = n_steps;
  opt.integrator = integrator;
  opt.record_every = record_every;
  memset(&out, 0, sizeof out);
  out.rec_t = rt;
  out.rec_x = rx;
  out.rec_u = ru;
  out.rec_f = rf;
  out.max_rows = max_rows;
  out.x_final = xf;
  status = FN(_simulate)(&in, &opt, &out);
  *rows = out.n_rows;
  *steps = out.steps_done;
  return status;
}

/* DOPRI54 from a fresh start (ctl zeroed by the caller), no breaks, no tables. */
static int sim_dopri54(const double* x0, const double* t_out, long long n_out, double rtol, const double* atol,
                       double h_max, long long max_steps, const double* p, const double* limits, double* rt,
                       double* rx, double* ru, double* rf, long long max_rows, long long* rows, double* xf,
                       double* ctl, long long* counts, double* peaks, long long* sat) {
  FN(_problem) in;
  FN(_adaptive) opt;
  FN(_rows) out;
  int status;
  in.x0 = x0;
  in.p = p;
  in.limits = limits;
  memset(&opt, 0, sizeof opt);
  opt.integrator = UP(_SIM_DOPRI54);
  opt.t_out = t_out;
  opt.n_out = n_out;
  opt.t_stop = t_out[n_out - 1];
  opt.rtol = rtol;
  opt.atol = atol;
  opt.h_max = h_max;
  opt.max_steps = max_steps;
  memset(&out, 0, sizeof out);
  out.rec_t = rt;
  out.rec_x = rx;
  out.rec_u = ru;
  out.rec_f = rf;
  out.max_rows = max_rows;
  out.x_final = xf;
  out.peaks = peaks;
  out.saturated = sat;
  out.counts = counts;
  status = FN(_simulate_adaptive)(&in, &opt, ctl, &out);
  *rows = out.n_rows;
  return status;
}

#endif
