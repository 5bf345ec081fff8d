/*
 * hapticbox firmware core: the device side of docs/device-protocol.md.
 *
 * Portable C11: no dynamic allocation, no floating point, no library calls.
 * One hbfw_t holds all state; the port allocates it statically.
 */
#ifndef HBFW_H
#define HBFW_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "hal.h"
#include "hbfw_wire.h"

#define HBFW_FW_MAJOR 0u
#define HBFW_FW_MINOR 1u
#define HBFW_FW_PATCH 0u

#define HBFW_TX_SIZE 1024u /* power of two */
#define HBFW_EVENTS 32u    /* power of two */

/* what the board is, for INFO (see the INFO frame in docs/device-protocol.md) */
typedef struct hbfw_board {
    char name[8];                 /* ASCII, NUL-padded */
    uint32_t timer_hz;            /* timer frequency, Hz */
    uint8_t timer_bits;           /* timer width, 8..32 */
    uint32_t min_period_ticks;    /* shortest period, ticks */
    uint32_t counts_num;          /* counts per knob rev = num/den; 0/0 unknown */
    uint32_t counts_den;
    uint8_t dac_bits;             /* 2..16 */
    int32_t dac_full_scale_uv;    /* µV at code -2^(dac_bits-1) (negated) */
    uint8_t adc_bits;             /* 1..16 */
    int32_t adc_min_uv;           /* µV at code 0 */
    int32_t adc_max_uv;           /* µV at code 2^adc_bits */
    int32_t torque_unm_per_v;     /* knob torque per reference volt, µN·m/V; 0 unknown */
    int32_t transducer_unm_per_v; /* transducer gain, µN·m/V; 0 unknown */
    uint16_t capabilities;        /* HBFW_CAP_* */
} hbfw_board_t;

enum hbfw_run_state { HBFW_IDLE = 0, HBFW_CONFIGURED = 1, HBFW_STREAMING = 2 };

/* device-side event records (for the software-in-the-loop and debugging) */
enum hbfw_event_kind {
    HBFW_EV_HELLO = 1,    /* code 1 connected / 0 version mismatch; a = host major<<8|minor */
    HBFW_EV_CONFIG = 2,   /* a = period_ticks, b = watchdog_ticks */
    HBFW_EV_START = 3,    /* a = first sample seq */
    HBFW_EV_STOP = 4,     /* a = run state before */
    HBFW_EV_ARM = 5,      /* a = status before */
    HBFW_EV_WATCHDOG = 6, /* t = t_zero, a = t_last_cmd, b = elapsed ticks, about = 0 */
    HBFW_EV_FAULT = 7,    /* a = status (lines) */
    HBFW_EV_DROP = 8,     /* code = enum hbfw_drop, about = frame type (0 unknown), a = length, b = seq */
    HBFW_EV_ERROR = 9,    /* an ERROR frame sent: code = error code, about = type, a = detail */
    HBFW_EV_TX_DROP = 10  /* a frame could not be queued: about = its type, a = its length */
};

enum hbfw_drop {
    HBFW_DROP_OVERSIZE = 1,
    HBFW_DROP_BAD_COBS = 2,
    HBFW_DROP_TRUNCATED = 3,
    HBFW_DROP_BAD_CRC = 4,
    HBFW_DROP_UNKNOWN_TYPE = 5,
    HBFW_DROP_CMD_REJECTED = 6,
    HBFW_DROP_CMD_OUT_OF_ORDER = 7,
    HBFW_DROP_CMD_LATE = 8 /* a late command dropped under DROP_LATE */
};

typedef struct hbfw_event {
    uint8_t kind;
    uint8_t code;
    uint16_t about;
    uint32_t t; /* device time, ticks */
    uint32_t a;
    uint32_t b;
} hbfw_event_t;

typedef struct hbfw {
    hbfw_board_t board;
    void *hal;
    uint32_t time_mask;

    /* receiver */
    uint8_t rx[HBFW_MAX_ENCODED];
    size_t rx_n;
    bool rx_over;

    /* transmitter ring: the core writes tx_head, the drain (hbfw_tx_pop, which a
     * port may call from a higher-priority interrupt) writes tx_tail */
    uint8_t tx[HBFW_TX_SIZE];
    volatile uint32_t tx_head; /* next write */
    volatile uint32_t tx_tail; /* next read */

    /* session */
    bool connected;
    uint8_t state;
    uint32_t period_ticks;
    uint32_t watchdog_ticks;
    uint8_t config_flags;

    /* latches and outputs */
    bool wd_latched;
    bool fault_latched;
    int16_t dac_out;
    bool enable_out;
    uint32_t lines; /* HAL_LINE_* at the latest read */

    /* sample / command bookkeeping */
    uint32_t next_seq;     /* the next SAMPLE's seq */
    uint32_t first_seq;    /* the first SAMPLE's seq of this streaming session */
    bool sent_any;         /* a SAMPLE was sent since START */
    bool accepted_any;     /* a command was accepted since START */
    uint32_t last_accepted;
    uint32_t t_last_cmd;   /* device time of the last accepted command, START or ARM */
    uint32_t applied_seq;  /* the seq answered by the command on the outputs */
    bool pending;          /* an accepted command waits for the next tick */
    bool pending_late;
    uint32_t pending_seq;
    int16_t pending_dac;
    bool pending_enable;
    uint16_t tick_flags;   /* CMD_NEW / CMD_MISSING / CMD_LATE of the latest tick */
    uint16_t sticky;       /* TX_DROPPED / RX_ERROR since the previous SAMPLE */

    /* edge age (EDGE_STALE) */
    bool edge_tracked;
    uint32_t edge_prev_t;
    int32_t edge_prev_count;
    uint32_t edge_age;
    uint32_t t_prev;

    uint32_t counters[HBFW_N_COUNTERS];

    hbfw_event_t events[HBFW_EVENTS];
    uint32_t ev_head;
    uint32_t ev_tail;
    uint32_t events_lost;
} hbfw_t;

/* reset everything; outputs safe (DAC 0, enable off); board is copied */
void hbfw_init(hbfw_t *fw, const hbfw_board_t *board, void *hal);

/* feed received bytes */
void hbfw_rx_byte(hbfw_t *fw, uint8_t byte);
void hbfw_rx(hbfw_t *fw, const uint8_t *data, size_t n);

/* one device period (the port's timer calls it while streaming; calling it
 * when not streaming only watches the fault lines) */
void hbfw_tick(hbfw_t *fw);

/* drain queued bytes: one byte (-1 when empty), or up to max bytes. These two
 * may run in an interrupt that preempts the rest of the core (single producer,
 * single consumer ring); every other function must not preempt another. */
int hbfw_tx_pop(hbfw_t *fw);
size_t hbfw_tx_take(hbfw_t *fw, uint8_t *out, size_t max);
size_t hbfw_tx_pending(const hbfw_t *fw);

/* the oldest event record not yet taken; false when there is none */
bool hbfw_event_pop(hbfw_t *fw, hbfw_event_t *out);

/* the port could not run a tick on time */
void hbfw_note_overrun(hbfw_t *fw);

uint16_t hbfw_status(const hbfw_t *fw);

#endif
