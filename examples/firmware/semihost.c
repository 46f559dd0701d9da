/* ARM semihosting calls (SYS_WRITE0, SYS_EXIT) through BKPT 0xAB on M-profile cores. */
#include "semihost.h"

static int sh_call(int op, const void* arg) {
  register int r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

void sh_write0(const char* text) { (void)sh_call(0x04, text); }

void sh_exit(int code) {
  /* AArch32: r1 is the reason itself; ADP_Stopped_ApplicationExit = success,
   * ADP_Stopped_RunTimeErrorUnknown = failure */
  (void)sh_call(0x18, (const void*)(code == 0 ? 0x20026 : 0x20023));
  for (;;) {
  }
}

void sh_put_hex32(unsigned long v) {
  char s[9];
  int i;
  for (i = 7; i >= 0; --i) {
    unsigned d = (unsigned)(v & 0xFu);
    s[i] = (char)(d < 10 ? '0' + d : 'a' + d - 10);
    v >>= 4;
  }
  s[8] = '\0';
  sh_write0(s);
}

void sh_put_uint(unsigned long v) {
  char s[12];
  int i = 11;
  s[i] = '\0';
  do {
    s[--i] = (char)('0' + v % 10);
    v /= 10;
  } while (v != 0 && i > 0);
  sh_write0(s + i);
}
