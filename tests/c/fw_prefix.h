/* Names of a firmware library from the prefixes given on the command line:
 * -DP=<p> (API prefix of the double build) and -DPU=<P> (its upper-case prefix).
 * PD(step) is <p>_step, PF(step) <p>_f32_step; the controller headers' macros are
 * QD(TS) <P>_CTRL_TS and QF(TS) <P>_F32_CTRL_TS. */
#ifndef FW_PREFIX_H
#define FW_PREFIX_H
#define CAT(a, b) a##b
#define XCAT(a, b) CAT(a, b)
#define PD(x) XCAT(XCAT(P, _), x)
#define PF(x) XCAT(XCAT(P, _f32_), x)
#define QD(x) XCAT(XCAT(PU, _CTRL_), x)
#define QF(x) XCAT(XCAT(PU, _F32_CTRL_), x)
#endif
