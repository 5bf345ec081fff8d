/* The software-in-the-loop HAL: every input and output is a field of hbfw_sil_io_t. */
#include <stddef.h>
#include <string.h>

#include "hbfw_sil.h"

static hbfw_sil_io_t *io_of(void *hal)
{
    return (hbfw_sil_io_t *)hal;
}

uint32_t hal_timer_now(void *hal)
{
    return io_of(hal)->timer;
}

void hal_read_encoder(void *hal, hal_encoder_t *out)
{
    const hbfw_sil_io_t *io = io_of(hal);
    out->count = io->count;
    out->edge_t = io->edge_t;
    out->edge_count = io->edge_count;
    out->no_edge = io->no_edge != 0;
}

uint16_t hal_read_adc(void *hal)
{
    return io_of(hal)->adc;
}

uint32_t hal_read_lines(void *hal)
{
    const hbfw_sil_io_t *io = io_of(hal);
    return (io->estop ? HAL_LINE_ESTOP : 0u) | (io->amp_fault ? HAL_LINE_AMP_FAULT : 0u);
}

void hal_write_dac(void *hal, int16_t code)
{
    io_of(hal)->dac = code;
    io_of(hal)->dac_writes++;
}

void hal_write_enable(void *hal, bool on)
{
    io_of(hal)->enable = on ? 1u : 0u;
    io_of(hal)->enable_writes++;
}

void hal_tick_start(void *hal, uint32_t period_ticks)
{
    io_of(hal)->ticking = 1;
    io_of(hal)->period_ticks = period_ticks;
}

void hal_tick_stop(void *hal)
{
    io_of(hal)->ticking = 0;
}

void hal_tx_kick(void *hal)
{
    io_of(hal)->tx_kicks++;
}

size_t hbfw_sil_size(void)
{
    return sizeof(hbfw_sil_t);
}

void hbfw_sil_default_board(hbfw_board_t *out)
{
    memset(out, 0, sizeof *out);
    memcpy(out->name, "SIL", 3);
    out->timer_hz = 80000000u;
    out->timer_bits = 32;
    out->min_period_ticks = 4000u; /* 20 kHz */
    out->counts_num = 128000u;
    out->counts_den = 9u;
    out->dac_bits = 16;
    out->dac_full_scale_uv = 10000000;
    out->adc_bits = 16;
    out->adc_min_uv = -10000000;
    out->adc_max_uv = 10000000;
    out->torque_unm_per_v = -274000;
    out->transducer_unm_per_v = 1000000;
    out->capabilities = HBFW_CAP_EDGE_CAPTURE | HBFW_CAP_ADC | HBFW_CAP_ENABLE | HBFW_CAP_ESTOP |
                        HBFW_CAP_AMP_FAULT;
}

void hbfw_sil_init(hbfw_sil_t *s, const hbfw_board_t *board)
{
    hbfw_board_t def;
    if (board == NULL) {
        hbfw_sil_default_board(&def);
        board = &def;
    }
    memset(&s->io, 0, sizeof s->io);
    s->io.no_edge = 1;
    hbfw_init(&s->core, board, &s->io);
}

hbfw_sil_io_t *hbfw_sil_io(hbfw_sil_t *s)
{
    return &s->io;
}

hbfw_t *hbfw_sil_core(hbfw_sil_t *s)
{
    return &s->core;
}

void hbfw_sil_feed(hbfw_sil_t *s, const uint8_t *data, size_t n)
{
    hbfw_rx(&s->core, data, n);
}

size_t hbfw_sil_drain(hbfw_sil_t *s, uint8_t *out, size_t max)
{
    return hbfw_tx_take(&s->core, out, max);
}

int hbfw_sil_event(hbfw_sil_t *s, hbfw_event_t *out)
{
    return hbfw_event_pop(&s->core, out) ? 1 : 0;
}

size_t hbfw_sil_counters(hbfw_sil_t *s, uint32_t *out, size_t max)
{
    s->core.counters[HBFW_SAMPLES] = s->core.next_seq;
    size_t n = max < HBFW_N_COUNTERS ? max : HBFW_N_COUNTERS;
    for (size_t i = 0; i < n; i++) {
        out[i] = s->core.counters[i];
    }
    return n;
}

uint32_t hbfw_sil_events_lost(const hbfw_sil_t *s)
{
    return s->core.events_lost;
}

uint32_t hbfw_sil_state(const hbfw_sil_t *s)
{
    return s->core.state;
}

uint32_t hbfw_sil_status(const hbfw_sil_t *s)
{
    return hbfw_status(&s->core);
}

uint32_t hbfw_sil_watchdog_ticks(const hbfw_sil_t *s)
{
    return s->core.watchdog_ticks;
}

#define PUT(v)                                                                                          \
    do {                                                                                                \
        if (n < max) {                                                                                  \
            out[n] = (uint32_t)(v);                                                                     \
        }                                                                                               \
        n++;                                                                                            \
    } while (0)

size_t hbfw_sil_struct_info(int which, uint32_t *out, size_t max)
{
    size_t n = 0;
    if (which == 0) {
        PUT(sizeof(hbfw_sil_io_t));
        PUT(offsetof(hbfw_sil_io_t, timer));
        PUT(offsetof(hbfw_sil_io_t, count));
        PUT(offsetof(hbfw_sil_io_t, edge_t));
        PUT(offsetof(hbfw_sil_io_t, edge_count));
        PUT(offsetof(hbfw_sil_io_t, no_edge));
        PUT(offsetof(hbfw_sil_io_t, estop));
        PUT(offsetof(hbfw_sil_io_t, amp_fault));
        PUT(offsetof(hbfw_sil_io_t, reserved0));
        PUT(offsetof(hbfw_sil_io_t, adc));
        PUT(offsetof(hbfw_sil_io_t, reserved1));
        PUT(offsetof(hbfw_sil_io_t, dac));
        PUT(offsetof(hbfw_sil_io_t, enable));
        PUT(offsetof(hbfw_sil_io_t, ticking));
        PUT(offsetof(hbfw_sil_io_t, period_ticks));
        PUT(offsetof(hbfw_sil_io_t, dac_writes));
        PUT(offsetof(hbfw_sil_io_t, enable_writes));
        PUT(offsetof(hbfw_sil_io_t, tx_kicks));
    } else if (which == 1) {
        PUT(sizeof(hbfw_board_t));
        PUT(offsetof(hbfw_board_t, name));
        PUT(offsetof(hbfw_board_t, timer_hz));
        PUT(offsetof(hbfw_board_t, timer_bits));
        PUT(offsetof(hbfw_board_t, min_period_ticks));
        PUT(offsetof(hbfw_board_t, counts_num));
        PUT(offsetof(hbfw_board_t, counts_den));
        PUT(offsetof(hbfw_board_t, dac_bits));
        PUT(offsetof(hbfw_board_t, dac_full_scale_uv));
        PUT(offsetof(hbfw_board_t, adc_bits));
        PUT(offsetof(hbfw_board_t, adc_min_uv));
        PUT(offsetof(hbfw_board_t, adc_max_uv));
        PUT(offsetof(hbfw_board_t, torque_unm_per_v));
        PUT(offsetof(hbfw_board_t, transducer_unm_per_v));
        PUT(offsetof(hbfw_board_t, capabilities));
    } else if (which == 2) {
        PUT(sizeof(hbfw_event_t));
        PUT(offsetof(hbfw_event_t, kind));
        PUT(offsetof(hbfw_event_t, code));
        PUT(offsetof(hbfw_event_t, about));
        PUT(offsetof(hbfw_event_t, t));
        PUT(offsetof(hbfw_event_t, a));
        PUT(offsetof(hbfw_event_t, b));
    }
    return n < max ? n : max;
}

int hbfw_sil_reencode(const uint8_t *wire, size_t n, uint8_t *out, size_t max)
{
    uint8_t raw[HBFW_MAX_ENCODED];
    uint8_t payload[HBFW_MAX_PAYLOAD];
    hbfw_msg_t m;
    int k = hbfw_cobs_decode(wire, n, raw, sizeof raw);
    if (k < 0) {
        return -1;
    }
    if (k < 3) {
        return -2;
    }
    size_t len = (size_t)k - 2u;
    if (hbfw_crc16(raw, len, 0xFFFFu) != hbfw_get_u16(raw + len)) {
        return -3;
    }
    enum hbfw_unpack_result r = hbfw_unpack(raw, len, &m);
    if (r == HBFW_UNPACK_UNKNOWN) {
        return -4;
    }
    if (r == HBFW_UNPACK_SHORT) {
        return -5;
    }
    if (r == HBFW_UNPACK_LONG) {
        return -6;
    }
    size_t p = hbfw_pack(&m, payload);
    if (max < p + 4u) {
        return -7;
    }
    return (int)hbfw_frame(payload, p, out);
}
