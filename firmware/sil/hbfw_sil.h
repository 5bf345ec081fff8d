/*
 * Software-in-the-loop build of the firmware core: a HAL whose inputs and
 * outputs are plain struct fields (set and read by a test or by Python
 * through ctypes), compiled with the core into libhbfw_sil.so.
 */
#ifndef HBFW_SIL_H
#define HBFW_SIL_H

#include <stddef.h>
#include <stdint.h>

#include "../core/hbfw.h"

typedef struct hbfw_sil_io {
    /* inputs, set by the caller before hbfw_tick() */
    uint32_t timer;      /* the free-running timer, ticks */
    int32_t count;       /* 4X encoder count */
    uint32_t edge_t;     /* latest edge time stamp, ticks */
    int32_t edge_count;  /* the count just after it */
    uint8_t no_edge;     /* 1: no edge yet */
    uint8_t estop;       /* 1: e-stop line asserted */
    uint8_t amp_fault;   /* 1: amplifier fault line asserted */
    uint8_t reserved0;
    uint16_t adc;        /* raw ADC code */
    uint16_t reserved1;
    /* outputs, written by the core through the HAL */
    int16_t dac;         /* the DAC code on the output */
    uint8_t enable;      /* the enable output */
    uint8_t ticking;     /* 1 between hal_tick_start and hal_tick_stop */
    uint32_t period_ticks; /* the period of the latest hal_tick_start */
    uint32_t dac_writes;   /* hal_write_dac calls */
    uint32_t enable_writes;/* hal_write_enable calls */
    uint32_t tx_kicks;     /* hal_tx_kick calls */
} hbfw_sil_io_t;

typedef struct hbfw_sil {
    hbfw_sil_io_t io;
    hbfw_t core;
} hbfw_sil_t;

/* sizeof(hbfw_sil_t), bytes: the caller allocates it */
size_t hbfw_sil_size(void);

/* the default board of the SIL: "SIL", 80 MHz 32-bit timer, 16-bit ±10 V DAC,
 * 16-bit ±10 V ADC, 128000/9 counts/rev, Haptic Box torque and transducer gains */
void hbfw_sil_default_board(hbfw_board_t *out);

/* reset io and the core; board NULL gives the default board */
void hbfw_sil_init(hbfw_sil_t *s, const hbfw_board_t *board);

hbfw_sil_io_t *hbfw_sil_io(hbfw_sil_t *s);
hbfw_t *hbfw_sil_core(hbfw_sil_t *s);

/* feed received bytes; drain up to max bytes to send (returns how many) */
void hbfw_sil_feed(hbfw_sil_t *s, const uint8_t *data, size_t n);
size_t hbfw_sil_drain(hbfw_sil_t *s, uint8_t *out, size_t max);

/* the oldest event (1) or none (0) */
int hbfw_sil_event(hbfw_sil_t *s, hbfw_event_t *out);

/* copy the HBFW_N_COUNTERS counters (samples updated); returns how many */
size_t hbfw_sil_counters(hbfw_sil_t *s, uint32_t *out, size_t max);

uint32_t hbfw_sil_events_lost(const hbfw_sil_t *s);
uint32_t hbfw_sil_state(const hbfw_sil_t *s);
uint32_t hbfw_sil_status(const hbfw_sil_t *s);
uint32_t hbfw_sil_watchdog_ticks(const hbfw_sil_t *s);

/* struct layouts, for the ctypes mirror to check itself against: which = 0
 * io, 1 board, 2 event; out[0] = sizeof, out[1..] = each field's offset in
 * declaration order; returns the number of values written */
size_t hbfw_sil_struct_info(int which, uint32_t *out, size_t max);

/* decode one wire frame (without its delimiter) with the core's codec and
 * encode it again into out (with delimiter); returns the wire length, or
 * -1 bad COBS, -2 too short, -3 bad CRC, -4 unknown type, -5 short payload,
 * -6 long payload, -7 out too small */
int hbfw_sil_reencode(const uint8_t *wire, size_t n, uint8_t *out, size_t max);

#endif
