/* STM32G431 startup: vector table (16 system + 102 peripheral entries), .data/.bss init, FPU on,
 * then main(). Unused interrupts go to a handler that stops in a loop for the debugger. */
#include <stdint.h>
#include <string.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);
void Reset_Handler(void);
void EXTI0_IRQHandler(void);

static void Default_Handler(void)
{
    for (;;) {
        __asm__ volatile("bkpt 0");
    }
}

typedef void (*vector_t)(void);
#define IRQS 102
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16 + IRQS] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler, [3] = Default_Handler, [4] = Default_Handler, [5] = Default_Handler,
    [6] = Default_Handler, [11] = Default_Handler, [12] = Default_Handler, [14] = Default_Handler,
    [15] = Default_Handler,
    [16 + 6] = EXTI0_IRQHandler, /* EXTI line 0: the ADXL355 DRDY on PA0 */
};

void Reset_Handler(void)
{
    memcpy(&_sdata, &_sidata, (size_t)((char *)&_edata - (char *)&_sdata));
    memset(&_sbss, 0, (size_t)((char *)&_ebss - (char *)&_sbss));
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20; /* CPACR: the FPU (CP10, CP11) */
    __asm__ volatile("dsb\n isb");
    (void)main();
    for (;;) {
    }
}
