/*
 * startup.c - reset and vector table for QEMU's mps2-an386 board
 * (ARM MPS2 with the AN386 Cortex-M4 image). Code runs from the board's
 * SSRAM1 at 0x00000000 (QEMU's -kernel loads the ELF there); .data, .bss
 * and the stack live in SSRAM2/3 at 0x20000000 (see qemu.ld).
 */
#include <stdint.h>

#include "board.h"

#define SCB_VTOR  (*(volatile uint32_t *)0xE000ED08u)
#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

extern uint32_t __StackTop;
extern uint32_t __data_load;
extern uint32_t __data_start;
extern uint32_t __data_end;
extern uint32_t __bss_start;
extern uint32_t __bss_end;

void Reset_Handler(void);
void Default_Handler(void);
void qemu_fault(uint32_t ipsr) __attribute__((noreturn));

/* Any unexpected exception ends the emulation with a distinctive status
 * (see board.c), rather than hanging until the host's timeout. */
void Default_Handler(void)
{
    uint32_t ipsr;
    __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
    qemu_fault(ipsr);
}

#define QEMU_WEAK_HANDLER(name) void name(void) __attribute__((weak, alias("Default_Handler")));
QEMU_WEAK_HANDLER(NMI_Handler)
QEMU_WEAK_HANDLER(HardFault_Handler)
QEMU_WEAK_HANDLER(MemManage_Handler)
QEMU_WEAK_HANDLER(BusFault_Handler)
QEMU_WEAK_HANDLER(UsageFault_Handler)
QEMU_WEAK_HANDLER(SVC_Handler)
QEMU_WEAK_HANDLER(DebugMon_Handler)
QEMU_WEAK_HANDLER(PendSV_Handler)
QEMU_WEAK_HANDLER(SysTick_Handler)

typedef void (*qemu_vector_t)(void);

/* 16 system vectors and the board's 32 external interrupts, all unused. */
#define QEMU_D4 Default_Handler, Default_Handler, Default_Handler, Default_Handler
__attribute__((section(".isr_vector"), used))
const qemu_vector_t qemu_vector_table[48] = {
    (qemu_vector_t)&__StackTop,
    Reset_Handler,
    NMI_Handler,
    HardFault_Handler,
    MemManage_Handler,
    BusFault_Handler,
    UsageFault_Handler,
    0, 0, 0, 0,
    SVC_Handler,
    DebugMon_Handler,
    0,
    PendSV_Handler,
    SysTick_Handler,
    QEMU_D4, QEMU_D4, QEMU_D4, QEMU_D4, QEMU_D4, QEMU_D4, QEMU_D4, QEMU_D4,
};

__attribute__((optimize("no-tree-loop-distribute-patterns")))
void Reset_Handler(void)
{
    uint32_t *src;
    uint32_t *dst;

    /* Same ABI as the MK22 image (hard float): enable the FPU. */
    SCB_CPACR |= (0xFu << 20);
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    SCB_VTOR = (uint32_t)(uintptr_t)&qemu_vector_table[0];

    for (src = &__data_load, dst = &__data_start; dst < &__data_end;) {
        *dst++ = *src++;
    }
    for (dst = &__bss_start; dst < &__bss_end;) {
        *dst++ = 0u;
    }
    (void)main();
    board_exit(BOARD_EXIT_OK);
}
