/* Host closed loop of a firmware controller: the double plant (2.2) of the scenario's
 * kernels, integrated by RK4 with u held over each sample period (zero-order hold), run
 * twice in lockstep, once with the double controller and once with the float32 one.
 *
 * Build with -DP=<prefix> -DCTRL_D="<p>_ctrl.h" -DCTRL_F="<p>_ctrl_f32.h" -DSIM_H, KERNELS_H.
 * Usage: fw_closed_loop n_steps substeps record_every u_max_x u_max_y u_max_z n_dump dump.txt
 * Prints "row k t x_t(d) x_t(f) u(d) u(f)" every record_every steps, then
 * "summary" with the maxima over all steps and the count of each status code, double
 * then float (see tests/test_firmware.py). The first
 * n_dump samples (y, ref) of the double run go to dump.txt, as test vectors. */
#include CTRL_D
#include CTRL_F
#include KERNELS_H
#include SIM_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "fw_prefix.h"

static casadi_int iw[64];
static casadi_real w[4096];

static void plant(const double* x, const double* u, double* xdot) {
  const casadi_real* arg[8];
  casadi_real* res[8];
  arg[0] = x;
  arg[1] = u;
  res[0] = xdot;
  PD(plant)(arg, res, iw, w, 0);
}

static void rk4(double* x, const double* u, double h) {
  double k1[12], k2[12], k3[12], k4[12], xs[12];
  int i;
  plant(x, u, k1);
  for (i = 0; i < 12; ++i) xs[i] = x[i] + 0.5 * h * k1[i];
  plant(xs, u, k2);
  for (i = 0; i < 12; ++i) xs[i] = x[i] + 0.5 * h * k2[i];
  plant(xs, u, k3);
  for (i = 0; i < 12; ++i) xs[i] = x[i] + h * k3[i];
  plant(xs, u, k4);
  for (i = 0; i < 12; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

int main(int argc, char** argv) {
  static const int y_index[] = QD(Y_INDEX);
  PD(ctx) cd;
  PF(ctx) cf;
  double xd[12], xf[12], ud[3], uf[3], yd[QD(NY)], ref[6] = {0, 0, 0, 0, 0, 0};
  float yf[QF(NY)], reff[6] = {0, 0, 0, 0, 0, 0}, uff[3];
  double dev[3] = {0, 0, 0}, du = 0, umax = 0, h;
  long n, k, rec, n_dump;
  int i, sub, subs, count_d[QD(NSTATUS)] = {0}, count_f[QF(NSTATUS)] = {0};
  FILE* dump;
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  if (argc != 9) return 2;
  n = atol(argv[1]);
  subs = atoi(argv[2]);
  rec = atol(argv[3]);
  n_dump = atol(argv[7]);
  PD(plant_work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg > 8 || sz_res > 8 || sz_iw > 64 || sz_w > 4096 || n < 1 || subs < 1 || rec < 1) return 2;
  dump = fopen(argv[8], "w");
  if (!dump) return 2;
  for (i = 0; i < 12; ++i) xd[i] = xf[i] = PD(x0)[i];
  PD(init)(&cd, NULL);
  PF(init)(&cf, NULL);
  for (i = 0; i < 3; ++i) {
    cd.u_max[i] = atof(argv[4 + i]);
    cf.u_max[i] = (float)cd.u_max[i];
  }
  h = QD(TS) / subs;
  for (k = 0; k < n; ++k) {
    int sd, sf;
    for (i = 0; i < QD(NY); ++i) {
      yd[i] = xd[y_index[i]];
      yf[i] = (float)xf[y_index[i]];
    }
    if (k < n_dump) {
      for (i = 0; i < QD(NY); ++i) fprintf(dump, "%.17g ", yd[i]);
      for (i = 0; i < 6; ++i) fprintf(dump, "%.17g ", ref[i]);
      fprintf(dump, "\n");
    }
    sd = PD(step)(&cd, yd, ref, ud);
    sf = PF(step)(&cf, yf, reff, uff);
    count_d[sd]++;
    count_f[sf]++;
    for (i = 0; i < 3; ++i) {
      uf[i] = uff[i];
      if (fabs(uf[i] - ud[i]) > du || !(uf[i] == uf[i])) du = fabs(uf[i] - ud[i]);
      if (fabs(ud[i]) > umax) umax = fabs(ud[i]);
    }
    if (k % rec == 0) {
      printf("row %ld %.17g", k, k * QD(TS));
      for (i = 0; i < 3; ++i) printf(" %.17g", xd[i]);
      for (i = 0; i < 3; ++i) printf(" %.17g", xf[i]);
      for (i = 0; i < 3; ++i) printf(" %.17g", ud[i]);
      for (i = 0; i < 3; ++i) printf(" %.17g", uf[i]);
      printf("\n");
    }
    for (sub = 0; sub < subs; ++sub) {
      rk4(xd, ud, h);
      rk4(xf, uf, h);
    }
    for (i = 0; i < 3; ++i) {
      double d = fabs(xf[i] - xd[i]);
      if (d > dev[i] || !(d == d)) dev[i] = d;
    }
  }
  fclose(dump);
  printf("summary %.17g %.17g %.17g %.17g %.17g", dev[0], dev[1], dev[2], du, umax);
  for (i = 0; i < 3; ++i) printf(" %.17g", xd[i]);
  for (i = 0; i < QD(NSTATUS); ++i) printf(" %d", count_d[i]);
  for (i = 0; i < QF(NSTATUS); ++i) printf(" %d", count_f[i]);
  printf("\n");
  return 0;
}
