/* SPDX-License-Identifier: MIT */
/* Bare-metal startup for a Cortex-M3 (QEMU's mps2-an385): the vector table, the reset
 * handler that lays out RAM for C, and fault handlers that report over semihosting.
 * Copy this file and the linker script for a new board; only the memory map changes. */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack; /* from the linker script */
extern int main(void);
extern void initialise_monitor_handles(void); /* newlib's librdimon: stdio over semihosting */

/* SYS_WRITE0 (0x04): print a NUL-terminated string through the debugger (QEMU). */
static void semihost_write0(const char *s)
{
    register uint32_t op __asm__("r0") = 0x04;
    register const char *arg __asm__("r1") = s;
    __asm__ volatile("bkpt 0xab" : "+r"(op) : "r"(arg) : "memory");
}

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst;
    for (dst = &_sdata; dst < &_edata;) *dst++ = *src++; /* initialised data from flash */
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;        /* zeroed data */
    initialise_monitor_handles();
    exit(main());
}

static void fault(const char *what)
{
    semihost_write0(what);
    exit(3);
}

void NMI_Handler(void) { fault("NMI\n"); }
void HardFault_Handler(void) { fault("HardFault (stack overflow, bad pointer or unaligned access)\n"); }
void MemManage_Handler(void) { fault("MemManage fault\n"); }
void BusFault_Handler(void) { fault("BusFault\n"); }
void UsageFault_Handler(void) { fault("UsageFault (undefined instruction or division by zero)\n"); }
void Default_Handler(void) { fault("unexpected interrupt\n"); }

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))&_estack, Reset_Handler, NMI_Handler, HardFault_Handler, MemManage_Handler,
    BusFault_Handler, UsageFault_Handler, 0, 0, 0, 0, Default_Handler, Default_Handler, 0,
    Default_Handler, Default_Handler,
};
