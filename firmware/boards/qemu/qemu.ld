/*
 * qemu.ld - linker script for QEMU's mps2-an386 (Cortex-M4).
 *
 * The board has 4 MB of SSRAM at 0x00000000 (code, QEMU's -kernel loads the
 * ELF there and the core fetches its reset vector from address 0) and 4 MB at
 * 0x20000000 (.data, .bss, stack). The regions below are limited to the
 * MK22FN1M0's budget (1 MB of code, 128 KB of RAM), so an image that links
 * here also fits the MCU.
 */
ENTRY(Reset_Handler)

MEMORY
{
    ROM (rx)  : ORIGIN = 0x00000000, LENGTH = 1024K
    RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

__stack_min = DEFINED(__stack_min) ? __stack_min : 0x2000;

SECTIONS
{
    .isr_vector :
    {
        KEEP(*(.isr_vector))
    } > ROM

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        *(.glue_7) *(.glue_7t) *(.vfp11_veneer) *(.v4_bx)
        . = ALIGN(4);
    } > ROM

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > ROM
    .ARM.exidx :
    {
        __exidx_start = .;
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
        __exidx_end = .;
    } > ROM

    .data : ALIGN(4)
    {
        __data_start = .;
        *(.data .data.*)
        . = ALIGN(4);
        __data_end = .;
    } > RAM AT > ROM
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        __bss_start = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        __bss_end = .;
    } > RAM

    __StackTop = ORIGIN(RAM) + LENGTH(RAM);
    __StackLimit = ALIGN(__bss_end, 8);
}

ASSERT(ADDR(.isr_vector) == 0, "the vector table must be at address 0")
ASSERT(__StackTop - __StackLimit >= __stack_min, "less than __stack_min bytes left for the stack")
