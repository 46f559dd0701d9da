/* ARM semihosting: the debugger (here qemu -semihosting) performs the call. */
#ifndef SEMIHOST_H
#define SEMIHOST_H

void sh_write0(const char* text); /* print a NUL-terminated string on the host */
void sh_exit(int code);           /* end the program: 0 = success */

/* text helpers, no libc */
void sh_put_hex32(unsigned long v);          /* 8 hex digits */
void sh_put_uint(unsigned long v);           /* decimal */

#endif
