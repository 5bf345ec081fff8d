/*
 * STM32F411 start-up: the vector table (at the flash origin, see the linker
 * script), the reset handler (copy .data, zero .bss, call main) and weak
 * default handlers. Written for this project; no vendor start-up file.
 */
#include <stdint.h>

extern uint32_t _estack;
extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss;

int main(void);
void Reset_Handler(void);
void Default_Handler(void);

/* the handlers the board uses; the rest stay on Default_Handler */
void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void MemManage_Handler(void) __attribute__((weak, alias("Default_Handler")));
void BusFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UsageFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SVC_Handler(void) __attribute__((weak, alias("Default_Handler")));
void DebugMon_Handler(void) __attribute__((weak, alias("Default_Handler")));
void PendSV_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void USART1_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));
void TIM5_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

typedef union vector {
    void (*handler)(void);
    uint32_t *stack;
} vector_t;

#define N_IRQ 86u /* STM32F411: IRQ 0 .. 85 */

__attribute__((section(".isr_vector"), used)) const vector_t vector_table[16u + N_IRQ] = {
    [0] = {.stack = &_estack},
    [1] = {.handler = Reset_Handler},
    [2] = {.handler = NMI_Handler},
    [3] = {.handler = HardFault_Handler},
    [4] = {.handler = MemManage_Handler},
    [5] = {.handler = BusFault_Handler},
    [6] = {.handler = UsageFault_Handler},
    [11] = {.handler = SVC_Handler},
    [12] = {.handler = DebugMon_Handler},
    [14] = {.handler = PendSV_Handler},
    [15] = {.handler = SysTick_Handler},
    [16u + 37u] = {.handler = USART1_IRQHandler},
    [16u + 50u] = {.handler = TIM5_IRQHandler},
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    (void)main();
    for (;;) {
    }
}

/* an unexpected exception: stop here (board.c overrides the faults to drop
 * the enable line first). Vector entries of interrupts the board never
 * enables are 0. The IWDG resets the MCU within IWDG_RELOAD_MS; the enable
 * line then floats low through its external pull-down. */
void Default_Handler(void)
{
    for (;;) {
    }
}
