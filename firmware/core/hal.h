/*
 * The hardware-abstraction interface the portable core (hbfw.c) calls.
 *
 * A board port implements every function below. The core passes back the
 * opaque `hal` pointer given to hbfw_init (a board port with one instance
 * may ignore it; the software-in-the-loop HAL uses it to find its struct).
 *
 * Timing contract: hbfw_tick() is called once per period from the port's
 * timer (between hal_tick_start and hal_tick_stop); hbfw_rx_byte()/hbfw_rx()
 * with received bytes; hbfw_tx_pop()/hbfw_tx_take() to drain bytes to the
 * link after hal_tx_kick(). The port must call these from contexts that do
 * not preempt one another (e.g. the timer and UART interrupts at the same
 * priority), since the core takes no locks.
 */
#ifndef HBFW_HAL_H
#define HBFW_HAL_H

#include <stdbool.h>
#include <stdint.h>

/* e-stop and amp-fault lines, as returned by hal_read_lines (1 = asserted) */
#define HAL_LINE_ESTOP 1u
#define HAL_LINE_AMP_FAULT 2u

/* one consistent snapshot of the encoder */
typedef struct hal_encoder {
    int32_t count;      /* 4X position count, wrapping modulo 2^32 */
    uint32_t edge_t;    /* time stamp of the latest edge, timer ticks (the hal_timer_now clock) */
    int32_t edge_count; /* the count just after that edge */
    bool no_edge;       /* no edge since power-up: edge_t and edge_count mean nothing */
} hal_encoder_t;

/* the free-running timer, ticks (timer_bits wide, zero-extended) */
uint32_t hal_timer_now(void *hal);

/* the encoder count and the latest edge, read at one instant */
void hal_read_encoder(void *hal, hal_encoder_t *out);

/* the latest transducer ADC conversion, raw code */
uint16_t hal_read_adc(void *hal);

/* the e-stop and amplifier-fault lines: HAL_LINE_* bits, 1 = asserted */
uint32_t hal_read_lines(void *hal);

/* set the amplifier reference: signed code in [-2^(dac_bits-1), 2^(dac_bits-1) - 1], 0 = 0 V */
void hal_write_dac(void *hal, int16_t code);

/* set the amplifier enable output */
void hal_write_enable(void *hal, bool on);

/* start calling hbfw_tick() every period_ticks, the first one period from now */
void hal_tick_start(void *hal, uint32_t period_ticks);

/* stop calling hbfw_tick() */
void hal_tick_stop(void *hal);

/* the core has queued bytes to send: start draining them with hbfw_tx_pop/take */
void hal_tx_kick(void *hal);

#endif
