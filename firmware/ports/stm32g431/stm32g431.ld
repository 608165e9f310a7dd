/* STM32G431KB/CB: 128 KB flash at 0x08000000, 32 KB SRAM at 0x20000000 (SRAM1 16 KB, SRAM2 6 KB,
 * CCM SRAM 10 KB aliased behind them). The README's budget (32 KB flash, 8 KB RAM including the
 * stack) is checked after the link (cmake/size_check.cmake). */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 126K
    CALIB (r)   : ORIGIN = 0x0801F800, LENGTH = 2K  /* page 63: the stored calibration (board.c) */
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 32K
}
_stack_size = 1K;
_calib_start = ORIGIN(CALIB); /* no section: nothing of the image lands in the calibration page */
ENTRY(Reset_Handler)
SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    .bss (NOLOAD) : {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(8);
        _ebss = .;
    } > RAM
    .stack (NOLOAD) : {
        . = ALIGN(8);
        . = . + _stack_size;
        _estack = .;
    } > RAM
}
