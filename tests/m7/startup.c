/* Minimal Cortex-M7 start-up for QEMU's mps2-an500 (code at 0x0, RAM at 0x20000000).
 * The reset handler enables the FPU (CPACR: CP10, CP11 full access), then hands over to
 * newlib's _start (rdimon.specs: semihosting for printf and the exit code). */
#include <stdint.h>

extern void _start(void);
extern uint32_t __stack;

void Reset_Handler(void) __attribute__((naked, noreturn));
void Default_Handler(void);

void Reset_Handler(void) {
    __asm volatile(
        "ldr r0, =0xE000ED88\n"   /* SCB->CPACR */
        "ldr r1, [r0]\n"
        "orr r1, r1, #(0xF << 20)\n"
        "str r1, [r0]\n"
        "dsb\n"
        "isb\n"
        "b _start\n");
}

void Default_Handler(void) {
    for (;;) {
    }
}

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&__stack), Reset_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, 0, 0, 0, 0,
    Default_Handler, Default_Handler, 0, Default_Handler, Default_Handler,
};
