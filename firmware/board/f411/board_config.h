/*
 * The STM32F411 "Black Pill" port: clocks, pins, link and what INFO reports.
 * Every figure the host needs is also sent in INFO; override with -D at build.
 */
#ifndef BOARD_CONFIG_H
#define BOARD_CONFIG_H

/* 25 MHz crystal (WeAct Black Pill v2/v3) -> PLL -> 100 MHz SYSCLK; APB1 50 MHz
 * (timers 100 MHz), APB2 100 MHz */
#define HSE_HZ 25000000u
#define SYSCLK_HZ 100000000u
#define PCLK2_HZ 100000000u
#define TIMER_HZ 100000000u /* TIM2, TIM5 on APB1 x2 */

/* host link: USART1 on PA9 (TX) / PA10 (RX), 8N1. 2 Mbaud is an exact divisor
 * of 100 MHz and carries 1 kHz with 82 % headroom; 4 Mbaud (also exact) is
 * needed for 10 kHz (docs/device-protocol.md, rates) */
#ifndef HBFW_BAUD
#define HBFW_BAUD 2000000u
#endif

/* INFO */
#define BOARD_NAME "F411BP"
#define BOARD_MIN_PERIOD_TICKS 10000u /* 10 kHz */
/* Haptic Box: HEDS-5540 500 lines, 4X = 2000 counts/motor rev, gear 128/18 */
#ifndef BOARD_COUNTS_NUM
#define BOARD_COUNTS_NUM 128000u
#define BOARD_COUNTS_DEN 9u
#endif
/* 16-bit SPI DAC (AD5541A class, offset binary) with a +/-10 V output stage */
#define BOARD_DAC_BITS 16u
#define BOARD_DAC_FULL_SCALE_UV 10000000
/* the 12-bit ADC sees 1.65 V + 0.15 * V_in through the front end: -11 V .. +11 V */
#define BOARD_ADC_BITS 12u
#define BOARD_ADC_MIN_UV (-11000000)
#define BOARD_ADC_MAX_UV 11000000
/* knob torque per reference volt and transducer gain of the Haptic Box;
 * 0 = unknown for another device */
#ifndef BOARD_TORQUE_UNM_PER_V
#define BOARD_TORQUE_UNM_PER_V (-274000)
#endif
#ifndef BOARD_TRANSDUCER_UNM_PER_V
#define BOARD_TRANSDUCER_UNM_PER_V 1000000
#endif

/* input filter of the encoder inputs on both timers: fCK_INT, N = 8 (80 ns) */
#define ENC_FILTER 3u

/* line polarity: 1 = the line is asserted when the pin reads high. With the
 * internal pull-ups, a broken wire reads high, i.e. asserted (fail-safe). */
#define ESTOP_ACTIVE_HIGH 1
#define AMP_FAULT_ACTIVE_HIGH 1

/* MCU watchdog (IWDG, LSI ~32 kHz / 32 = 1 ms per count): resets the MCU when the
 * main loop, or the tick while streaming, stops. The enable line then floats
 * and its external pull-down disables the amplifier. */
#define IWDG_RELOAD_MS 50u

#endif
