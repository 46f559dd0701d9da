/* Test vectors through both precisions of a firmware controller, on the host or bare
 * metal (Cortex-M4 in qemu, with examples/firmware/startup.c and semihost.c).
 *
 * Build with -DP=<prefix> -DPU=<PREFIX> -DCTRL_D="<p>_ctrl.h" -DCTRL_F="<p>_ctrl_f32.h" and
 * -DVECTORS="vectors.h" (defines N_VEC, VEC[N_VEC][NY + 6] = y, ref in SI, U_MAX[3]).
 * Prints one line per step: "v k status_d u_d(3, hex of the 64 bits) status_f u_f(3, hex
 * of the 32 bits)". On the Cortex-M4 it then times N_TIME steps of each precision with
 * SysTick and a calibration loop of known length: "time ticks_d ticks_f ticks_cal n_cal". */
#include CTRL_D
#include CTRL_F
#include VECTORS

#include "fw_prefix.h"

#ifdef __arm__
#include "semihost.h"
#define PUT(s) sh_write0(s)
#define PUT_HEX(v) sh_put_hex32(v)
#define PUT_INT(v) sh_put_uint(v)
#else
#include <stdio.h>
#define PUT(s) fputs(s, stdout)
#define PUT_HEX(v) printf("%08lx", (unsigned long)(v))
#define PUT_INT(v) printf("%lu", (unsigned long)(v))
#endif

typedef union {
  double d;
  unsigned long long u;
} bits64;
typedef union {
  float f;
  unsigned long u; /* 32 bits on both targets used here (checked in main) */
  unsigned int i;
} bits32;

static PD(ctx) cd;
static PF(ctx) cf;
static double yd[QD(NY)], rd[6], ud[3];
static float yf[QD(NY)], rf[6], uf[3];

static void load(int k) {
  int i;
  for (i = 0; i < QD(NY); ++i) {
    yd[i] = VEC[k][i];
    yf[i] = (float)VEC[k][i];
  }
  for (i = 0; i < 6; ++i) {
    rd[i] = VEC[k][QD(NY) + i];
    rf[i] = (float)VEC[k][QD(NY) + i];
  }
}

static void reset(void) {
  int i;
  PD(init)(&cd, 0);
  PF(init)(&cf, 0);
  for (i = 0; i < 3; ++i) {
    cd.u_max[i] = U_MAX[i];
    cf.u_max[i] = (float)U_MAX[i];
  }
}

#ifdef __arm__
#define SYST_CSR (*(volatile unsigned long*)0xE000E010u)
#define SYST_RVR (*(volatile unsigned long*)0xE000E014u)
#define SYST_CVR (*(volatile unsigned long*)0xE000E018u)
#define N_TIME 200
#define N_CAL 200000ul

static unsigned long now(void) { return SYST_CVR; }

static void timing(void) {
  unsigned long t0, t1, td, tf, tc, n = N_CAL;
  int k;
  SYST_RVR = 0xFFFFFFu;
  SYST_CVR = 0;
  SYST_CSR = 5; /* enable, processor clock */
  reset();
  t0 = now();
  for (k = 0; k < N_TIME; ++k) {
    load(k % N_VEC);
    (void)PD(step)(&cd, yd, rd, ud);
  }
  t1 = now();
  td = (t0 - t1) & 0xFFFFFFu;
  reset();
  t0 = now();
  for (k = 0; k < N_TIME; ++k) {
    load(k % N_VEC);
    (void)PF(step)(&cf, yf, rf, uf);
  }
  t1 = now();
  tf = (t0 - t1) & 0xFFFFFFu;
  t0 = now();
  /* two instructions per turn: subs, bne */
  __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
  t1 = now();
  tc = (t0 - t1) & 0xFFFFFFu;
  PUT("time ");
  PUT_INT(td);
  PUT(" ");
  PUT_INT(tf);
  PUT(" ");
  PUT_INT(tc);
  PUT(" ");
  PUT_INT(2 * N_CAL);
  PUT(" ");
  PUT_INT(N_TIME);
  PUT("\n");
}
#endif

int main(void) {
  int k, i;
  if (sizeof(bits32) != 4 && sizeof(float) != 4) return 1;
  reset();
  for (k = 0; k < N_VEC; ++k) {
    int sd, sf;
    load(k);
    sd = PD(step)(&cd, yd, rd, ud);
    sf = PF(step)(&cf, yf, rf, uf);
    PUT("v ");
    PUT_INT(k);
    PUT(" ");
    PUT_INT(sd);
    for (i = 0; i < 3; ++i) {
      bits64 b;
      b.d = ud[i];
      PUT(" ");
      PUT_HEX((unsigned long)(b.u >> 32));
      PUT_HEX((unsigned long)(b.u & 0xFFFFFFFFu));
    }
    PUT(" ");
    PUT_INT(sf);
    for (i = 0; i < 3; ++i) {
      bits32 b;
      b.i = 0;
      b.f = uf[i];
      PUT(" ");
      PUT_HEX((unsigned long)b.i);
    }
    PUT("\n");
  }
#ifdef __arm__
  timing();
#endif
  return 0;
}
