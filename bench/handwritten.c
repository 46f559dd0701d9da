/* Hand-written RK4 closed loop for afmgen's benchmark: the state-feedback scenarios.
 *
 * Written by a person for speed, not generated: the plant (2.2) per axis with the
 * Van der Waals force (2.4) on z, and an affine control law u = K_e e + K_z z + K_F F_ts
 * (every afmgen state-feedback law has this form; afmgen's design.json lists K as
 * controller_notes.law_gains). Zero reference. Built by afmgen/tools/bench.py:
 *   cc -O2 -std=c99 -ffp-contract=off -fPIC -shared handwritten.c -lm
 *
 * par[8*3 + 3]: per axis i (stride 8) m_t, m_p, k_t, k_p, c_t, c_p, T, eps; then
 * R_H r_t / 180, A_H r_t / 6, z_b.  K[3 * 15]: row-major, columns e_1(3) e_2(3) z_1(3)
 * z_2(3) F(3).  x[12]: x_t, v_t, x_p, v_p (SI), advanced in place by n RK4 steps.
 */
#include <math.h>

typedef struct {
  double inv_mt[3], inv_mp[3], kt[3], kp[3], ct[3], cp[3], T[3], ekt[3];
  double cr, ca, zb;
  double K[45];
} hw_model;

static void rhs(const hw_model* m, const double* x, double* dx) {
  double e[6], z[6], F[3] = {0.0, 0.0, 0.0}, u[3];
  double g = m->zb + x[2], ig2 = 1.0 / (g * g), ig8 = ig2 * ig2 * ig2 * ig2;
  int i, j;
  F[2] = m->cr * ig8 - m->ca * ig2;
  for (i = 0; i < 3; ++i) {
    e[i] = x[i];
    e[3 + i] = x[3 + i];
    z[i] = m->kt[i] * (x[6 + i] - x[i]);
    z[3 + i] = m->ekt[i] * (x[9 + i] - x[3 + i]);
  }
  for (i = 0; i < 3; ++i) {
    const double* k = m->K + 15 * i;
    double acc = 0.0;
    for (j = 0; j < 6; ++j) acc += k[j] * e[j] + k[6 + j] * z[j];
    u[i] = acc + k[12] * F[0] + k[13] * F[1] + k[14] * F[2];
  }
  for (i = 0; i < 3; ++i) {
    double spring = m->kt[i] * (x[i] - x[6 + i]);
    dx[i] = x[3 + i];
    dx[3 + i] = (F[i] - m->ct[i] * x[3 + i] - spring) * m->inv_mt[i];
    dx[6 + i] = x[9 + i];
    dx[9 + i] = (m->T[i] * u[i] - m->cp[i] * x[9 + i] - m->kp[i] * x[6 + i] + spring) * m->inv_mp[i];
  }
}

int hw_simulate(const double* par, const double* K, double* x, double dt, long long n) {
  hw_model m;
  double k1[12], k2[12], k3[12], k4[12], xs[12];
  long long s;
  int i;
  for (i = 0; i < 3; ++i) {
    const double* p = par + 8 * i;
    m.inv_mt[i] = 1.0 / p[0];
    m.inv_mp[i] = 1.0 / p[1];
    m.kt[i] = p[2];
    m.kp[i] = p[3];
    m.ct[i] = p[4];
    m.cp[i] = p[5];
    m.T[i] = p[6];
    m.ekt[i] = p[7] * p[2];
  }
  m.cr = par[24];
  m.ca = par[25];
  m.zb = par[26];
  for (i = 0; i < 45; ++i) m.K[i] = K[i];
  for (s = 0; s < n; ++s) {
    rhs(&m, x, k1);
    for (i = 0; i < 12; ++i) xs[i] = x[i] + 0.5 * dt * k1[i];
    rhs(&m, xs, k2);
    for (i = 0; i < 12; ++i) xs[i] = x[i] + 0.5 * dt * k2[i];
    rhs(&m, xs, k3);
    for (i = 0; i < 12; ++i) xs[i] = x[i] + dt * k3[i];
    rhs(&m, xs, k4);
    for (i = 0; i < 12; ++i) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    if (!(x[2] - x[2] == 0.0)) return 1;
  }
  return 0;
}
