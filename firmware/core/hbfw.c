/* hapticbox firmware core: framing, session state machine, watchdog, sample/command bookkeeping. */
#include "hbfw.h"

#include <stdatomic.h>

static void event(hbfw_t *fw, uint8_t kind, uint8_t code, uint16_t about, uint32_t a, uint32_t b)
{
    if (fw->ev_head - fw->ev_tail >= HBFW_EVENTS) {
        fw->events_lost++;
        return;
    }
    hbfw_event_t *e = &fw->events[fw->ev_head & (HBFW_EVENTS - 1u)];
    e->kind = kind;
    e->code = code;
    e->about = about;
    e->t = hal_timer_now(fw->hal);
    e->a = a;
    e->b = b;
    fw->ev_head++;
}

static void count(hbfw_t *fw, enum hbfw_counter c)
{
    fw->counters[c]++;
}

static void outputs_safe(hbfw_t *fw)
{
    hal_write_dac(fw->hal, 0);
    hal_write_enable(fw->hal, false);
    fw->dac_out = 0;
    fw->enable_out = false;
    fw->pending = false;
}

/* queue one frame whole, or drop it whole */
static void send(hbfw_t *fw, const hbfw_msg_t *m)
{
    uint8_t payload[HBFW_MAX_PAYLOAD];
    uint8_t wire[HBFW_MAX_ENCODED + 1u];
    size_t n = hbfw_pack(m, payload);
    size_t w = hbfw_frame(payload, n, wire);
    uint32_t used = fw->tx_head - fw->tx_tail;
    if (w == 0 || HBFW_TX_SIZE - used < w) {
        count(fw, HBFW_TX_DROPPED);
        fw->sticky |= HBFW_ST_TX_DROPPED;
        event(fw, HBFW_EV_TX_DROP, 0, m->type, (uint32_t)w, 0);
        return;
    }
    uint32_t head = fw->tx_head;
    for (size_t i = 0; i < w; i++) {
        fw->tx[(head + i) & (HBFW_TX_SIZE - 1u)] = wire[i];
    }
    atomic_signal_fence(memory_order_release); /* the bytes before the index that publishes them */
    fw->tx_head = head + (uint32_t)w;
    hal_tx_kick(fw->hal);
}

static void msg_init(hbfw_msg_t *m, uint8_t type)
{
    m->type = type;
    for (size_t i = 0; i < HBFW_MAX_FIELDS; i++) {
        m->v[i] = 0;
    }
    for (size_t i = 0; i < 8; i++) {
        m->text[i] = 0;
    }
}

uint16_t hbfw_status(const hbfw_t *fw)
{
    uint32_t s = fw->tick_flags | fw->sticky;
    if (fw->lines & HAL_LINE_ESTOP) {
        s |= HBFW_ST_ESTOP;
    }
    if (fw->lines & HAL_LINE_AMP_FAULT) {
        s |= HBFW_ST_AMP_FAULT;
    }
    if (fw->enable_out) {
        s |= HBFW_ST_ENABLED;
    }
    if (fw->wd_latched) {
        s |= HBFW_ST_WATCHDOG_LATCHED;
    }
    if (fw->fault_latched) {
        s |= HBFW_ST_FAULT_LATCHED;
    }
    if (fw->state == HBFW_STREAMING) {
        s |= HBFW_ST_STREAMING;
    }
    if (fw->connected) {
        s |= HBFW_ST_CONNECTED;
    }
    return (uint16_t)s;
}

static void send_error(hbfw_t *fw, uint16_t tag, enum hbfw_error code, uint8_t about, uint32_t detail)
{
    hbfw_msg_t m;
    msg_init(&m, HBFW_ERROR);
    m.v[ERROR_TAG] = tag;
    m.v[ERROR_CODE] = (uint32_t)code;
    m.v[ERROR_ABOUT] = about;
    m.v[ERROR_DETAIL] = detail;
    event(fw, HBFW_EV_ERROR, (uint8_t)code, about, detail, tag);
    send(fw, &m);
}

static void send_ack(hbfw_t *fw, uint16_t tag, uint8_t acked)
{
    hbfw_msg_t m;
    msg_init(&m, HBFW_ACK);
    m.v[ACK_TAG] = tag;
    m.v[ACK_ACKED] = acked;
    m.v[ACK_STATE] = fw->state;
    m.v[ACK_STATUS] = hbfw_status(fw);
    m.v[ACK_NEXT_SEQ] = fw->next_seq;
    send(fw, &m);
}

static void send_info(hbfw_t *fw, uint16_t tag)
{
    const hbfw_board_t *b = &fw->board;
    hbfw_msg_t m;
    msg_init(&m, HBFW_INFO);
    m.v[INFO_TAG] = tag;
    m.v[INFO_PROTO_MAJOR] = HBFW_PROTO_MAJOR;
    m.v[INFO_PROTO_MINOR] = HBFW_PROTO_MINOR;
    m.v[INFO_FW_MAJOR] = HBFW_FW_MAJOR;
    m.v[INFO_FW_MINOR] = HBFW_FW_MINOR;
    m.v[INFO_FW_PATCH] = HBFW_FW_PATCH;
    for (size_t i = 0; i < 8; i++) {
        m.text[i] = (uint8_t)b->name[i];
    }
    m.v[INFO_TIMER_HZ] = b->timer_hz;
    m.v[INFO_TIMER_BITS] = b->timer_bits;
    m.v[INFO_MIN_PERIOD] = b->min_period_ticks;
    m.v[INFO_COUNTS_NUM] = b->counts_num;
    m.v[INFO_COUNTS_DEN] = b->counts_den;
    m.v[INFO_DAC_BITS] = b->dac_bits;
    m.v[INFO_DAC_FS_UV] = (uint32_t)b->dac_full_scale_uv;
    m.v[INFO_ADC_BITS] = b->adc_bits;
    m.v[INFO_ADC_MIN_UV] = (uint32_t)b->adc_min_uv;
    m.v[INFO_ADC_MAX_UV] = (uint32_t)b->adc_max_uv;
    m.v[INFO_TORQUE_UNM_PER_V] = (uint32_t)b->torque_unm_per_v;
    m.v[INFO_TRANSDUCER_UNM_PER_V] = (uint32_t)b->transducer_unm_per_v;
    m.v[INFO_CAPABILITIES] = b->capabilities;
    send(fw, &m);
}

static void send_stats(hbfw_t *fw, uint16_t tag)
{
    hbfw_msg_t m;
    msg_init(&m, HBFW_STATS);
    m.v[STATS_TAG] = tag;
    m.v[STATS_STATE] = fw->state;
    m.v[STATS_STATUS] = hbfw_status(fw);
    fw->counters[HBFW_SAMPLES] = fw->next_seq;
    for (size_t i = 0; i < HBFW_N_COUNTERS; i++) {
        m.v[STATS_COUNTERS + i] = fw->counters[i];
    }
    send(fw, &m);
}

void hbfw_init(hbfw_t *fw, const hbfw_board_t *board, void *hal)
{
    uint8_t *p = (uint8_t *)fw;
    for (size_t i = 0; i < sizeof *fw; i++) {
        p[i] = 0;
    }
    fw->board = *board;
    fw->hal = hal;
    fw->time_mask = board->timer_bits >= 32u ? 0xFFFFFFFFu : ((1u << board->timer_bits) - 1u);
    fw->state = HBFW_IDLE;
    fw->applied_seq = HBFW_NO_COMMAND;
    fw->lines = hal_read_lines(hal);
    outputs_safe(fw);
}

static void stop_streaming(hbfw_t *fw)
{
    if (fw->state == HBFW_STREAMING) {
        hal_tick_stop(fw->hal);
        fw->state = HBFW_CONFIGURED;
    }
    outputs_safe(fw);
}

static void on_hello(hbfw_t *fw, const hbfw_msg_t *m)
{
    uint16_t tag = (uint16_t)m->v[HELLO_TAG];
    uint32_t host = (m->v[HELLO_MAJOR] << 8) | m->v[HELLO_MINOR];
    stop_streaming(fw);
    fw->state = HBFW_IDLE;
    fw->connected = m->v[HELLO_MAJOR] == HBFW_PROTO_MAJOR;
    event(fw, HBFW_EV_HELLO, fw->connected ? 1u : 0u, HBFW_HELLO, host, 0);
    send_info(fw, tag);
    if (!fw->connected) {
        send_error(fw, tag, HBFW_ERR_VERSION_MISMATCH, HBFW_HELLO, (HBFW_PROTO_MAJOR << 8) | HBFW_PROTO_MINOR);
    }
}

static void on_config(hbfw_t *fw, const hbfw_msg_t *m)
{
    uint16_t tag = (uint16_t)m->v[CONFIG_TAG];
    if (!fw->connected) {
        send_error(fw, tag, HBFW_ERR_NOT_CONNECTED, HBFW_CONFIG, 0);
        return;
    }
    if (fw->state == HBFW_STREAMING) {
        send_error(fw, tag, HBFW_ERR_BAD_STATE, HBFW_CONFIG, fw->state);
        return;
    }
    uint32_t period = m->v[CONFIG_PERIOD];
    uint32_t wd_us = m->v[CONFIG_WATCHDOG_US];
    uint32_t flags = m->v[CONFIG_FLAGS];
    uint32_t half = fw->time_mask / 2u + 1u; /* 2^(timer_bits-1) */
    uint32_t max_period = fw->board.timer_hz < half ? fw->board.timer_hz : half;
    if (flags & ~HBFW_CONFIG_DROP_LATE) {
        send_error(fw, tag, HBFW_ERR_BAD_CONFIG, HBFW_CONFIG, 3);
        return;
    }
    if (period < fw->board.min_period_ticks || period > max_period || period == 0) {
        send_error(fw, tag, HBFW_ERR_BAD_CONFIG, HBFW_CONFIG, 1);
        return;
    }
    uint64_t wd = wd_us == 0 ? 3ull * period : (uint64_t)wd_us * fw->board.timer_hz / 1000000u;
    if (wd_us > 1000000u || wd < 2ull * period || wd >= half) {
        send_error(fw, tag, HBFW_ERR_BAD_CONFIG, HBFW_CONFIG, 2);
        return;
    }
    fw->period_ticks = period;
    fw->watchdog_ticks = (uint32_t)wd;
    fw->config_flags = (uint8_t)flags;
    fw->state = HBFW_CONFIGURED;
    event(fw, HBFW_EV_CONFIG, 0, HBFW_CONFIG, period, fw->watchdog_ticks);
    send_ack(fw, tag, HBFW_CONFIG);
}

static void on_start(hbfw_t *fw, uint16_t tag)
{
    if (!fw->connected) {
        send_error(fw, tag, HBFW_ERR_NOT_CONNECTED, HBFW_START, 0);
        return;
    }
    if (fw->state == HBFW_IDLE) {
        send_error(fw, tag, HBFW_ERR_BAD_STATE, HBFW_START, fw->state);
        return;
    }
    if (fw->state == HBFW_CONFIGURED) {
        outputs_safe(fw);
        fw->state = HBFW_STREAMING;
        fw->first_seq = fw->next_seq;
        fw->sent_any = false;
        fw->accepted_any = false;
        fw->applied_seq = HBFW_NO_COMMAND;
        fw->tick_flags = 0;
        fw->t_last_cmd = hal_timer_now(fw->hal);
        fw->edge_tracked = false;
        event(fw, HBFW_EV_START, 0, HBFW_START, fw->first_seq, fw->period_ticks);
        hal_tick_start(fw->hal, fw->period_ticks);
    }
    send_ack(fw, tag, HBFW_START);
}

static void on_stop(hbfw_t *fw, uint16_t tag)
{
    event(fw, HBFW_EV_STOP, 0, HBFW_STOP, fw->state, 0);
    stop_streaming(fw);
    send_ack(fw, tag, HBFW_STOP);
}

static void on_arm(hbfw_t *fw, uint16_t tag)
{
    if (!fw->connected) {
        send_error(fw, tag, HBFW_ERR_NOT_CONNECTED, HBFW_ARM, 0);
        return;
    }
    fw->lines = hal_read_lines(fw->hal);
    if (fw->lines) {
        send_error(fw, tag, HBFW_ERR_LINES_ASSERTED, HBFW_ARM, hbfw_status(fw));
        return;
    }
    event(fw, HBFW_EV_ARM, 0, HBFW_ARM, hbfw_status(fw), 0);
    fw->wd_latched = false;
    fw->fault_latched = false;
    fw->pending = false;
    fw->applied_seq = HBFW_NO_COMMAND;
    fw->t_last_cmd = hal_timer_now(fw->hal);
    send_ack(fw, tag, HBFW_ARM);
}

static void drop_command(hbfw_t *fw, enum hbfw_counter c, enum hbfw_drop why, uint32_t seq)
{
    count(fw, c);
    event(fw, HBFW_EV_DROP, (uint8_t)why, HBFW_COMMAND, hbfw_payload_size(HBFW_COMMAND), seq);
}

static void on_command(hbfw_t *fw, const hbfw_msg_t *m)
{
    uint32_t seq = m->v[COMMAND_SEQ];
    int32_t dac = hbfw_sdiff(m->v[COMMAND_DAC], 0);
    uint32_t flags = m->v[COMMAND_FLAGS];
    int32_t half = (int32_t)1 << (fw->board.dac_bits - 1u);
    if (!fw->connected || fw->state != HBFW_STREAMING || fw->wd_latched || fw->fault_latched) {
        drop_command(fw, HBFW_CMD_REJECTED, HBFW_DROP_CMD_REJECTED, seq);
        return;
    }
    if ((flags & ~1u) || dac < -half || dac > half - 1) {
        drop_command(fw, HBFW_CMD_REJECTED, HBFW_DROP_CMD_REJECTED, seq);
        return;
    }
    uint32_t newest = fw->next_seq - 1u;
    if (!fw->sent_any || hbfw_sdiff(seq, newest) > 0 || hbfw_sdiff(seq, fw->first_seq) < 0 ||
        (fw->accepted_any && hbfw_sdiff(seq, fw->last_accepted) <= 0)) {
        drop_command(fw, HBFW_CMD_OUT_OF_ORDER, HBFW_DROP_CMD_OUT_OF_ORDER, seq);
        return;
    }
    bool late = seq != newest;
    if (late) {
        count(fw, HBFW_CMD_LATE);
        if (fw->config_flags & HBFW_CONFIG_DROP_LATE) {
            event(fw, HBFW_EV_DROP, HBFW_DROP_CMD_LATE, HBFW_COMMAND, hbfw_payload_size(HBFW_COMMAND), seq);
            return;
        }
    } else {
        count(fw, HBFW_CMD_ON_TIME);
    }
    fw->pending = true;
    fw->pending_late = late;
    fw->pending_seq = seq;
    fw->pending_dac = (int16_t)dac;
    fw->pending_enable = (flags & 1u) != 0;
    fw->accepted_any = true;
    fw->last_accepted = seq;
    fw->t_last_cmd = hal_timer_now(fw->hal);
}

static void rx_drop(hbfw_t *fw, enum hbfw_counter c, enum hbfw_drop why, uint8_t type, size_t len)
{
    count(fw, c);
    fw->sticky |= HBFW_ST_RX_ERROR;
    event(fw, HBFW_EV_DROP, (uint8_t)why, type, (uint32_t)len, 0);
}

static void on_frame(hbfw_t *fw)
{
    uint8_t raw[HBFW_MAX_ENCODED];
    size_t n = fw->rx_n;
    bool over = fw->rx_over;
    fw->rx_n = 0;
    fw->rx_over = false;
    if (over) {
        rx_drop(fw, HBFW_RX_OVERSIZE, HBFW_DROP_OVERSIZE, 0, n);
        return;
    }
    if (n == 0) {
        return; /* empty frame: extra delimiters are allowed */
    }
    int m = hbfw_cobs_decode(fw->rx, n, raw, sizeof raw);
    if (m < 0) {
        rx_drop(fw, HBFW_RX_BAD_COBS, HBFW_DROP_BAD_COBS, 0, n);
        return;
    }
    size_t len = (size_t)m;
    if (len < 3) {
        rx_drop(fw, HBFW_RX_TRUNCATED, HBFW_DROP_TRUNCATED, 0, len);
        return;
    }
    len -= 2;
    if (hbfw_crc16(raw, len, 0xFFFFu) != hbfw_get_u16(raw + len)) {
        rx_drop(fw, HBFW_RX_BAD_CRC, HBFW_DROP_BAD_CRC, 0, len);
        return;
    }
    count(fw, HBFW_RX_FRAMES);
    uint8_t type = raw[0];
    hbfw_msg_t msg;
    /* the device accepts only host -> device frames, each of its exact length */
    enum hbfw_unpack_result r = type < 0x80u ? hbfw_unpack(raw, len, &msg) : HBFW_UNPACK_UNKNOWN;
    if (r == HBFW_UNPACK_UNKNOWN) {
        rx_drop(fw, HBFW_RX_UNKNOWN_TYPE, HBFW_DROP_UNKNOWN_TYPE, type, len);
        send_error(fw, 0, HBFW_ERR_UNKNOWN_TYPE, type, 0);
        return;
    }
    if (r != HBFW_UNPACK_OK) {
        bool shorter = r == HBFW_UNPACK_SHORT;
        rx_drop(fw, shorter ? HBFW_RX_TRUNCATED : HBFW_RX_OVERSIZE,
                shorter ? HBFW_DROP_TRUNCATED : HBFW_DROP_OVERSIZE, type, len);
        if (type != HBFW_COMMAND) {
            send_error(fw, 0, HBFW_ERR_BAD_LENGTH, type, (uint32_t)len);
        }
        return;
    }
    uint16_t tag = (uint16_t)msg.v[REQ_TAG];
    switch (type) {
    case HBFW_HELLO: on_hello(fw, &msg); break;
    case HBFW_CONFIG: on_config(fw, &msg); break;
    case HBFW_START: on_start(fw, tag); break;
    case HBFW_STOP: on_stop(fw, tag); break;
    case HBFW_ARM: on_arm(fw, tag); break;
    case HBFW_COMMAND: on_command(fw, &msg); break;
    case HBFW_STATS_REQUEST: send_stats(fw, tag); break;
    default: break; /* hbfw_unpack knows no other host -> device type */
    }
}

void hbfw_rx_byte(hbfw_t *fw, uint8_t byte)
{
    if (byte == 0) {
        on_frame(fw);
        return;
    }
    if (fw->rx_n >= HBFW_MAX_ENCODED) {
        fw->rx_over = true;
        return;
    }
    fw->rx[fw->rx_n++] = byte;
}

void hbfw_rx(hbfw_t *fw, const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        hbfw_rx_byte(fw, data[i]);
    }
}

static void latch_fault(hbfw_t *fw)
{
    outputs_safe(fw);
    fw->fault_latched = true;
    count(fw, HBFW_FAULT_TRIPS);
    uint16_t st = hbfw_status(fw);
    event(fw, HBFW_EV_FAULT, 0, 0, st, 0);
    send_error(fw, 0, HBFW_ERR_FAULT_LINE, 0, st);
}

static void trip_watchdog(hbfw_t *fw, uint32_t seq)
{
    outputs_safe(fw);
    fw->wd_latched = true;
    count(fw, HBFW_WATCHDOG_TRIPS);
    uint32_t t_zero = hal_timer_now(fw->hal);
    uint32_t elapsed = (t_zero - fw->t_last_cmd) & fw->time_mask;
    hbfw_msg_t m;
    msg_init(&m, HBFW_WATCHDOG);
    m.v[WD_SEQ] = seq;
    m.v[WD_T_ZERO] = t_zero;
    m.v[WD_T_LAST_CMD] = fw->t_last_cmd;
    m.v[WD_ELAPSED] = elapsed;
    m.v[WD_CMD_SEQ] = fw->applied_seq;
    m.v[WD_TICKS] = fw->watchdog_ticks;
    event(fw, HBFW_EV_WATCHDOG, 0, 0, fw->t_last_cmd, elapsed);
    send(fw, &m);
}

static uint16_t edge_flags(hbfw_t *fw, uint32_t t, const hal_encoder_t *enc)
{
    if (enc->no_edge) {
        fw->edge_tracked = false;
        return HBFW_ST_NO_EDGE;
    }
    uint32_t mask = fw->time_mask;
    if (!fw->edge_tracked || enc->edge_t != fw->edge_prev_t || enc->edge_count != fw->edge_prev_count) {
        fw->edge_age = (t - enc->edge_t) & mask;
    } else {
        uint32_t step = (t - fw->t_prev) & mask;
        fw->edge_age = fw->edge_age > 0xFFFFFFFFu - step ? 0xFFFFFFFFu : fw->edge_age + step;
    }
    fw->edge_tracked = true;
    fw->edge_prev_t = enc->edge_t;
    fw->edge_prev_count = enc->edge_count;
    fw->t_prev = t;
    return fw->edge_age > mask / 2u ? HBFW_ST_EDGE_STALE : 0u;
}

void hbfw_tick(hbfw_t *fw)
{
    /* 1. inputs, at one instant */
    uint32_t t = hal_timer_now(fw->hal) & fw->time_mask;
    hal_encoder_t enc;
    hal_read_encoder(fw->hal, &enc);
    uint16_t adc = hal_read_adc(fw->hal);
    fw->lines = hal_read_lines(fw->hal);

    /* 2. fault lines, in every state */
    if (fw->lines && !fw->fault_latched) {
        latch_fault(fw);
    }
    if (fw->state != HBFW_STREAMING) {
        return;
    }
    uint32_t seq = fw->next_seq;

    /* 3. watchdog; 4. the command */
    uint16_t flags = 0;
    if (!fw->wd_latched && !fw->fault_latched) {
        if (((t - fw->t_last_cmd) & fw->time_mask) >= fw->watchdog_ticks) {
            trip_watchdog(fw, seq);
        } else if (fw->pending) {
            hal_write_dac(fw->hal, fw->pending_dac);
            hal_write_enable(fw->hal, fw->pending_enable);
            fw->dac_out = fw->pending_dac;
            fw->enable_out = fw->pending_enable;
            fw->applied_seq = fw->pending_seq;
            fw->pending = false;
            flags |= HBFW_ST_CMD_NEW;
            if (fw->pending_late) {
                flags |= HBFW_ST_CMD_LATE;
            }
        } else if (fw->sent_any) {
            count(fw, HBFW_CMD_MISSING);
            flags |= HBFW_ST_CMD_MISSING;
        }
    }
    fw->tick_flags = flags;

    /* 5. the sample */
    hbfw_msg_t m;
    msg_init(&m, HBFW_SAMPLE);
    m.v[SAMPLE_SEQ] = seq;
    m.v[SAMPLE_T] = t;
    m.v[SAMPLE_COUNT] = (uint32_t)enc.count;
    m.v[SAMPLE_EDGE_T] = enc.no_edge ? 0u : enc.edge_t & fw->time_mask;
    m.v[SAMPLE_EDGE_COUNT] = (uint32_t)(enc.no_edge ? enc.count : enc.edge_count);
    m.v[SAMPLE_ADC] = adc;
    uint16_t ef = edge_flags(fw, t, &enc);
    m.v[SAMPLE_DAC] = (uint32_t)(int32_t)fw->dac_out;
    m.v[SAMPLE_CMD_SEQ] = fw->applied_seq;
    fw->next_seq = seq + 1u;
    fw->sent_any = true;
    m.v[SAMPLE_STATUS] = (uint32_t)(hbfw_status(fw) | ef);
    fw->sticky = 0;
    send(fw, &m);
}

int hbfw_tx_pop(hbfw_t *fw)
{
    uint32_t tail = fw->tx_tail;
    if (fw->tx_head == tail) {
        return -1;
    }
    atomic_signal_fence(memory_order_acquire);
    uint8_t b = fw->tx[tail & (HBFW_TX_SIZE - 1u)];
    fw->tx_tail = tail + 1u;
    return b;
}

size_t hbfw_tx_take(hbfw_t *fw, uint8_t *out, size_t max)
{
    size_t n = 0;
    int b;
    while (n < max && (b = hbfw_tx_pop(fw)) >= 0) {
        out[n++] = (uint8_t)b;
    }
    return n;
}

size_t hbfw_tx_pending(const hbfw_t *fw)
{
    return (size_t)(fw->tx_head - fw->tx_tail);
}

bool hbfw_event_pop(hbfw_t *fw, hbfw_event_t *out)
{
    if (fw->ev_head == fw->ev_tail) {
        return false;
    }
    *out = fw->events[fw->ev_tail & (HBFW_EVENTS - 1u)];
    fw->ev_tail++;
    return true;
}

void hbfw_note_overrun(hbfw_t *fw)
{
    count(fw, HBFW_TICK_OVERRUNS);
}
