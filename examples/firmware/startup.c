/* Minimal Cortex-M4 start-up for the MPS2 AN386 board (and qemu -M mps2-an386):
 * vector table, .data copy, .bss clear, FPU on, main(), semihosting exit with its code. */
#include "semihost.h"

extern unsigned long _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

void Reset_Handler(void);
static void Fault_Handler(void) { sh_write0("fault\n"); sh_exit(1); }

/* initial stack pointer, then the 15 system exception vectors */
typedef struct {
  unsigned long* sp;
  void (*handler[15])(void);
} vector_table;

__attribute__((section(".vectors"), used)) static const vector_table vectors = {
    &_estack,
    {Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, 0, 0, 0, 0,
     Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler},
};

void Reset_Handler(void) {
  unsigned long *src = &_sidata, *dst = &_sdata;
  while (dst < &_edata) *dst++ = *src++;
  for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  /* CPACR: full access to the coprocessors CP10, CP11 (the FPv4-SP unit) */
  *(volatile unsigned long*)0xE000ED88u |= 0xFul << 20;
  __asm__ volatile("dsb\n\tisb" ::: "memory");
  sh_exit(main());
}
