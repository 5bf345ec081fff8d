/*
 * Native unit tests of the firmware core (run by `make -C firmware test` and
 * by tests/firmware/test_native.py). The core runs on the software-in-the-loop
 * HAL, stepped tick by tick: nothing here depends on wall-clock time.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../sil/hbfw_sil.h"

static int failures;
static int checks;

#define CHECK(cond)                                                                                     \
    do {                                                                                                \
        checks++;                                                                                       \
        if (!(cond)) {                                                                                  \
            failures++;                                                                                 \
            printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);                                      \
        }                                                                                               \
    } while (0)

#define CHECK_EQ(a, b)                                                                                  \
    do {                                                                                                \
        long long va_ = (long long)(a), vb_ = (long long)(b);                                           \
        checks++;                                                                                       \
        if (va_ != vb_) {                                                                               \
            failures++;                                                                                 \
            printf("FAIL %s:%d: %s == %s (%lld != %lld)\n", __FILE__, __LINE__, #a, #b, va_, vb_);      \
        }                                                                                               \
    } while (0)

static hbfw_sil_t sil;
#define IO (sil.io)
#define FW (sil.core)
#define PERIOD 80000u /* 1 kHz at 80 MHz */

/* --- frame helpers ------------------------------------------------------- */

static size_t build(uint8_t type, const uint32_t *v, size_t nv, uint8_t *wire)
{
    hbfw_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = type;
    for (size_t i = 0; i < nv; i++) {
        m.v[i] = v[i];
    }
    uint8_t payload[HBFW_MAX_PAYLOAD];
    size_t n = hbfw_pack(&m, payload);
    return hbfw_frame(payload, n, wire);
}

static void send_frame(uint8_t type, const uint32_t *v, size_t nv)
{
    uint8_t wire[HBFW_MAX_ENCODED + 1];
    size_t n = build(type, v, nv, wire);
    hbfw_sil_feed(&sil, wire, n);
}

static void send_req(uint8_t type, uint32_t tag)
{
    uint32_t v[1] = {tag};
    send_frame(type, v, 1);
}

static void send_cmd(uint32_t seq, int16_t dac, int enable)
{
    uint32_t v[3] = {seq, (uint32_t)(int32_t)dac, enable ? 1u : 0u};
    send_frame(HBFW_COMMAND, v, 3);
}

/* decoded device frames, drained from the core */
#define MAXF 64
static hbfw_msg_t got[MAXF];
static int ngot;

static void drain(void)
{
    uint8_t buf[4096];
    size_t n = hbfw_sil_drain(&sil, buf, sizeof buf);
    ngot = 0;
    size_t start = 0;
    for (size_t i = 0; i < n; i++) {
        if (buf[i] != 0) {
            continue;
        }
        uint8_t raw[HBFW_MAX_ENCODED];
        int k = hbfw_cobs_decode(buf + start, i - start, raw, sizeof raw);
        CHECK(k >= 3);
        if (k >= 3 && ngot < MAXF) {
            size_t len = (size_t)k - 2u;
            CHECK_EQ(hbfw_crc16(raw, len, 0xFFFF), hbfw_get_u16(raw + len));
            CHECK_EQ(hbfw_unpack(raw, len, &got[ngot]), HBFW_UNPACK_OK);
            ngot++;
        }
        start = i + 1;
    }
    CHECK_EQ(start, n); /* every frame ends with its delimiter */
}

static const hbfw_msg_t *find(uint8_t type)
{
    for (int i = 0; i < ngot; i++) {
        if (got[i].type == type) {
            return &got[i];
        }
    }
    return NULL;
}

/* one device period: advance the timer, tick, collect what was sent */
static void tick(void)
{
    IO.timer += PERIOD;
    hbfw_tick(&FW);
    drain();
}

static const hbfw_msg_t *tick_sample(void)
{
    tick();
    const hbfw_msg_t *s = find(HBFW_SAMPLE);
    CHECK(s != NULL);
    return s;
}

static void fresh(void)
{
    hbfw_sil_init(&sil, NULL);
    IO.timer = 1000;
}

static void connect_and_stream(uint32_t watchdog_us, uint32_t flags)
{
    fresh();
    uint32_t hello[3] = {1, HBFW_PROTO_MAJOR, HBFW_PROTO_MINOR};
    send_frame(HBFW_HELLO, hello, 3);
    uint32_t cfg[4] = {2, PERIOD, watchdog_us, flags};
    send_frame(HBFW_CONFIG, cfg, 4);
    send_req(HBFW_START, 3);
    drain();
    CHECK_EQ(ngot, 3);
    CHECK_EQ(got[0].type, HBFW_INFO);
    CHECK_EQ(got[1].type, HBFW_ACK);
    CHECK_EQ(got[2].type, HBFW_ACK);
    CHECK_EQ(got[2].v[ACK_ACKED], HBFW_START);
    CHECK_EQ(got[2].v[ACK_STATE], HBFW_STREAMING);
    CHECK_EQ(IO.ticking, 1);
    CHECK_EQ(IO.period_ticks, PERIOD);
}

/* --- tests ----------------------------------------------------------------- */

static void test_crc(void)
{
    CHECK_EQ(hbfw_crc16((const uint8_t *)"123456789", 9, 0xFFFF), 0x29B1);
    CHECK_EQ(hbfw_crc16((const uint8_t *)"", 0, 0xFFFF), 0xFFFF);
    CHECK_EQ(hbfw_crc16((const uint8_t *)"6789", 4, hbfw_crc16((const uint8_t *)"12345", 5, 0xFFFF)), 0x29B1);
}

static void cobs_case(const uint8_t *raw, size_t n, const uint8_t *enc, size_t m)
{
    uint8_t out[600];
    uint8_t back[600];
    CHECK_EQ(hbfw_cobs_encode(raw, n, out), m);
    CHECK(memcmp(out, enc, m) == 0);
    CHECK_EQ(hbfw_cobs_decode(enc, m, back, sizeof back), (int)n);
    CHECK(memcmp(back, raw, n) == 0);
}

static void test_cobs(void)
{
    static const uint8_t r1[] = {0x00}, e1[] = {0x01, 0x01};
    static const uint8_t r2[] = {0x11, 0x22, 0x00, 0x33}, e2[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    static const uint8_t r3[] = {0x11, 0x00, 0x00, 0x00}, e3[] = {0x02, 0x11, 0x01, 0x01, 0x01};
    cobs_case(r1, 1, e1, 2);
    cobs_case(r2, 4, e2, 5);
    cobs_case(r3, 4, e3, 5);
    uint8_t run[255], enc[300];
    for (int i = 0; i < 254; i++) {
        run[i] = (uint8_t)(i + 1);
    }
    enc[0] = 0xFF;
    memcpy(enc + 1, run, 254);
    cobs_case(run, 254, enc, 255); /* canonical: no trailing empty block */
    uint8_t out[8];
    static const uint8_t bad1[] = {0x05, 0x11}, bad2[] = {0x03, 0x11, 0x00}, bad3[] = {0x00};
    CHECK_EQ(hbfw_cobs_decode(bad1, 2, out, sizeof out), -1);
    CHECK_EQ(hbfw_cobs_decode(bad2, 3, out, sizeof out), -1);
    CHECK_EQ(hbfw_cobs_decode(bad3, 1, out, sizeof out), -1);
    static const uint8_t big[] = {0x04, 1, 2, 3};
    CHECK_EQ(hbfw_cobs_decode(big, 4, out, 2), -1); /* does not fit */
}

static void test_layouts_and_documented_frame(void)
{
    CHECK_EQ(hbfw_payload_size(HBFW_COMMAND), 8);
    CHECK_EQ(hbfw_payload_size(HBFW_SAMPLE), 31);
    CHECK_EQ(hbfw_payload_size(HBFW_INFO), 57);
    CHECK_EQ(hbfw_payload_size(HBFW_STATS), 70);
    CHECK_EQ(hbfw_payload_size(0x42), 0);
    uint8_t wire[16];
    uint32_t v[3] = {1, (uint32_t)(int32_t)-1000, 1};
    static const uint8_t doc[] = {0x03, 0x06, 0x01, 0x01, 0x01, 0x06, 0x18, 0xfc, 0x01, 0xdb, 0xa5, 0x00};
    CHECK_EQ(build(HBFW_COMMAND, v, 3, wire), 12);
    CHECK(memcmp(wire, doc, 12) == 0);
    CHECK_EQ(hbfw_sdiff(0, 0xFFFFFFFFu), 1);
    CHECK_EQ(hbfw_sdiff(0xFFFFFFFFu, 0), -1);
    CHECK_EQ(hbfw_sdiff(0x80000000u, 0), -2147483647 - 1);
}

static void test_handshake(void)
{
    fresh();
    uint32_t cfg[4] = {2, PERIOD, 0, 0};
    send_frame(HBFW_CONFIG, cfg, 4); /* before HELLO */
    drain();
    CHECK_EQ(ngot, 1);
    CHECK_EQ(got[0].type, HBFW_ERROR);
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_NOT_CONNECTED);
    CHECK_EQ(got[0].v[ERROR_TAG], 2);

    uint32_t hello[3] = {77, HBFW_PROTO_MAJOR, 5}; /* another minor is fine */
    send_frame(HBFW_HELLO, hello, 3);
    drain();
    CHECK_EQ(ngot, 1);
    CHECK_EQ(got[0].type, HBFW_INFO);
    CHECK_EQ(got[0].v[INFO_TAG], 77);
    CHECK_EQ(got[0].v[INFO_PROTO_MAJOR], HBFW_PROTO_MAJOR);
    CHECK_EQ(got[0].v[INFO_TIMER_HZ], 80000000u);
    CHECK_EQ(got[0].v[INFO_COUNTS_NUM], 128000u);
    CHECK_EQ(got[0].v[INFO_COUNTS_DEN], 9u);
    CHECK(memcmp(got[0].text, "SIL\0\0\0\0\0", 8) == 0);
    CHECK(hbfw_sil_status(&sil) & HBFW_ST_CONNECTED);
}

static void test_version_mismatch(void)
{
    fresh();
    uint32_t hello[3] = {5, HBFW_PROTO_MAJOR + 1u, 0};
    send_frame(HBFW_HELLO, hello, 3);
    drain();
    CHECK_EQ(ngot, 2);
    CHECK_EQ(got[0].type, HBFW_INFO);
    CHECK_EQ(got[1].type, HBFW_ERROR);
    CHECK_EQ(got[1].v[ERROR_CODE], HBFW_ERR_VERSION_MISMATCH);
    CHECK_EQ(got[1].v[ERROR_DETAIL], (HBFW_PROTO_MAJOR << 8) | HBFW_PROTO_MINOR);
    CHECK(!(hbfw_sil_status(&sil) & HBFW_ST_CONNECTED));
    uint32_t cfg[4] = {6, PERIOD, 0, 0};
    send_frame(HBFW_CONFIG, cfg, 4);
    send_req(HBFW_START, 7);
    drain();
    CHECK_EQ(ngot, 2);
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_NOT_CONNECTED);
    CHECK_EQ(got[1].v[ERROR_CODE], HBFW_ERR_NOT_CONNECTED);
    CHECK_EQ(hbfw_sil_state(&sil), HBFW_IDLE);
    CHECK_EQ(IO.ticking, 0);
}

static void test_config_validation(void)
{
    fresh();
    uint32_t hello[3] = {1, HBFW_PROTO_MAJOR, 0};
    send_frame(HBFW_HELLO, hello, 3);
    drain();
    struct {
        uint32_t period, wd_us, flags, detail;
    } bad[] = {
        {3999, 0, 0, 1},          /* faster than min_period_ticks (20 kHz) */
        {80000001u, 0, 0, 1},     /* slower than 1 Hz */
        {PERIOD, 1500, 0, 2},     /* watchdog < 2 periods */
        {PERIOD, 1000001u, 0, 2}, /* watchdog > 1 s */
        {PERIOD, 0, 2, 3},        /* unknown flag */
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        uint32_t cfg[4] = {9, bad[i].period, bad[i].wd_us, bad[i].flags};
        send_frame(HBFW_CONFIG, cfg, 4);
        drain();
        CHECK_EQ(ngot, 1);
        CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_BAD_CONFIG);
        CHECK_EQ(got[0].v[ERROR_DETAIL], bad[i].detail);
    }
    CHECK_EQ(hbfw_sil_state(&sil), HBFW_IDLE);
    send_req(HBFW_START, 4); /* not configured */
    drain();
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_BAD_STATE);
    uint32_t cfg[4] = {9, PERIOD, 2500, 0};
    send_frame(HBFW_CONFIG, cfg, 4);
    drain();
    CHECK_EQ(got[0].type, HBFW_ACK);
    CHECK_EQ(hbfw_sil_watchdog_ticks(&sil), 200000u); /* 2.5 ms at 80 MHz */
}

static void test_streaming_and_command_at_next_tick(void)
{
    connect_and_stream(0, 0);
    CHECK_EQ(hbfw_sil_watchdog_ticks(&sil), 3u * PERIOD);
    uint32_t first = got[2].v[ACK_NEXT_SEQ];
    IO.count = -5;
    IO.no_edge = 0;
    IO.edge_t = IO.timer + PERIOD - 77;
    IO.edge_count = -5;
    IO.adc = 4242;
    const hbfw_msg_t *s = tick_sample();
    CHECK_EQ(s->v[SAMPLE_SEQ], first);
    CHECK_EQ(s->v[SAMPLE_T], IO.timer);
    CHECK_EQ((int32_t)s->v[SAMPLE_COUNT], -5);
    CHECK_EQ(s->v[SAMPLE_EDGE_T], IO.edge_t);
    CHECK_EQ(s->v[SAMPLE_ADC], 4242);
    CHECK_EQ(s->v[SAMPLE_CMD_SEQ], HBFW_NO_COMMAND);
    CHECK(!(s->v[SAMPLE_STATUS] & HBFW_ST_CMD_MISSING)); /* nothing was expected at the first tick */
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_STREAMING);
    CHECK(!(s->v[SAMPLE_STATUS] & HBFW_ST_NO_EDGE));

    send_cmd(first, -1234, 1);
    CHECK_EQ(IO.dac, 0); /* not applied on arrival */
    CHECK_EQ(IO.enable, 0);
    s = tick_sample();
    CHECK_EQ(IO.dac, -1234); /* applied at the next tick */
    CHECK_EQ(IO.enable, 1);
    CHECK_EQ((int16_t)s->v[SAMPLE_DAC], -1234);
    CHECK_EQ(s->v[SAMPLE_CMD_SEQ], first);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_CMD_NEW);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_ENABLED);
    CHECK_EQ(s->v[SAMPLE_SEQ], first + 1);
    for (uint32_t k = 2; k < 50; k++) {
        send_cmd(first + k - 1, (int16_t)(k * 100), 1);
        s = tick_sample();
        CHECK_EQ(s->v[SAMPLE_SEQ], first + k);
        CHECK_EQ((int16_t)s->v[SAMPLE_DAC], (int16_t)(k * 100));
    }
    uint32_t c[HBFW_N_COUNTERS];
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_ON_TIME], 49);
    CHECK_EQ(c[HBFW_CMD_MISSING], 0);
    CHECK_EQ(c[HBFW_CMD_LATE], 0);
    CHECK_EQ(c[HBFW_SAMPLES], first + 50);
}

static void test_late_missing_out_of_order(void)
{
    connect_and_stream(10000, 0); /* 10 periods of watchdog */
    const hbfw_msg_t *s = tick_sample(); /* seq 0 */
    uint32_t s0 = s->v[SAMPLE_SEQ];
    s = tick_sample(); /* seq 1, no command for seq 0: missing */
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_CMD_MISSING);
    send_cmd(s0, 111, 1); /* late: answers 0, newest is 1 */
    s = tick_sample();
    CHECK_EQ(IO.dac, 111);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_CMD_LATE);
    send_cmd(s0, 222, 1);      /* a duplicate: out of order */
    send_cmd(s0 + 100, 333, 1); /* a future sample: out of order */
    send_cmd(s0 + 2, 444, 1);  /* on time */
    send_cmd(s0 + 1, 555, 1);  /* older than the last accepted: out of order */
    s = tick_sample();
    CHECK_EQ(IO.dac, 444);
    uint32_t c[HBFW_N_COUNTERS];
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_LATE], 1);
    CHECK_EQ(c[HBFW_CMD_ON_TIME], 1);
    CHECK_EQ(c[HBFW_CMD_OUT_OF_ORDER], 3);
    CHECK_EQ(c[HBFW_CMD_MISSING], 1);
    tick_sample(); /* a second miss */
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_MISSING], 2);
    CHECK_EQ(IO.dac, 444); /* holds */

    /* DROP_LATE: a late command is counted and not applied */
    connect_and_stream(10000, HBFW_CONFIG_DROP_LATE);
    s0 = tick_sample()->v[SAMPLE_SEQ];
    tick_sample();
    send_cmd(s0, 999, 1);
    tick_sample();
    CHECK_EQ(IO.dac, 0);
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_LATE], 1);
    /* a command before any sample, and out-of-range values, are refused */
    connect_and_stream(0, 0);
    send_cmd(0, 5, 1);
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_OUT_OF_ORDER], 1);
    s0 = tick_sample()->v[SAMPLE_SEQ];
    uint32_t v[3] = {s0, 5, 3}; /* a reserved flag bit */
    send_frame(HBFW_COMMAND, v, 3);
    tick_sample();
    CHECK_EQ(IO.dac, 0);
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_CMD_REJECTED], 1);
}

static void test_watchdog_trips_and_latches(void)
{
    connect_and_stream(0, 0); /* 3 periods */
    uint32_t n = tick_sample()->v[SAMPLE_SEQ];
    IO.timer += PERIOD / 4; /* the command arrives a quarter period after the sample */
    uint32_t t_cmd = IO.timer;
    send_cmd(n, 2000, 1);
    IO.timer -= PERIOD / 4;
    tick_sample(); /* n+1: applied */
    CHECK_EQ(IO.dac, 2000);
    CHECK_EQ(IO.enable, 1);
    tick_sample(); /* n+2 */
    tick_sample(); /* n+3: 2.75 periods since the command */
    CHECK_EQ(IO.dac, 2000);
    CHECK_EQ(IO.enable, 1);
    uint32_t trips_before = FW.counters[HBFW_WATCHDOG_TRIPS];
    tick(); /* n+4: 3.75 periods: trip */
    CHECK_EQ(IO.dac, 0);
    CHECK_EQ(IO.enable, 0);
    CHECK_EQ(FW.counters[HBFW_WATCHDOG_TRIPS], trips_before + 1);
    CHECK_EQ(ngot, 2);
    CHECK_EQ(got[0].type, HBFW_WATCHDOG); /* before the tick's sample */
    CHECK_EQ(got[0].v[WD_SEQ], n + 4);
    CHECK_EQ(got[0].v[WD_T_LAST_CMD], t_cmd);
    CHECK_EQ(got[0].v[WD_ELAPSED], IO.timer - t_cmd);
    CHECK_EQ(got[0].v[WD_ELAPSED], 3u * PERIOD + 3u * PERIOD / 4u);
    CHECK_EQ(got[0].v[WD_CMD_SEQ], n);
    CHECK_EQ(got[0].v[WD_TICKS], 3u * PERIOD);
    CHECK_EQ(got[1].type, HBFW_SAMPLE);
    CHECK(got[1].v[SAMPLE_STATUS] & HBFW_ST_WATCHDOG_LATCHED);
    CHECK(!(got[1].v[SAMPLE_STATUS] & HBFW_ST_ENABLED));
    hbfw_event_t ev;
    int saw = 0;
    while (hbfw_sil_event(&sil, &ev)) {
        if (ev.kind == HBFW_EV_WATCHDOG) {
            saw = 1;
            CHECK_EQ(ev.b, 3u * PERIOD + 3u * PERIOD / 4u);
            CHECK_EQ(ev.t, IO.timer);
        }
    }
    CHECK(saw);
    /* latched: commands are rejected, the outputs stay safe */
    uint32_t seq = got[1].v[SAMPLE_SEQ];
    for (int k = 0; k < 5; k++) {
        send_cmd(seq, 3000, 1);
        seq = tick_sample()->v[SAMPLE_SEQ];
        CHECK_EQ(IO.dac, 0);
        CHECK_EQ(IO.enable, 0);
        CHECK(got[0].v[SAMPLE_STATUS] & HBFW_ST_WATCHDOG_LATCHED);
    }
    CHECK_EQ(FW.counters[HBFW_CMD_REJECTED], 5);
    CHECK_EQ(FW.counters[HBFW_WATCHDOG_TRIPS], trips_before + 1); /* once */
    /* re-arm: cleared, outputs stay safe until the next command */
    send_req(HBFW_ARM, 12);
    drain();
    CHECK_EQ(got[0].type, HBFW_ACK);
    CHECK(!(got[0].v[ACK_STATUS] & HBFW_ST_WATCHDOG_LATCHED));
    seq = tick_sample()->v[SAMPLE_SEQ];
    CHECK_EQ(IO.enable, 0);
    send_cmd(seq, 3000, 1);
    tick_sample();
    CHECK_EQ(IO.dac, 3000);
    CHECK_EQ(IO.enable, 1);
}

static void test_bad_crc_never_reaches_the_dac(void)
{
    connect_and_stream(0, 0);
    uint32_t seq = tick_sample()->v[SAMPLE_SEQ];
    uint32_t writes = IO.dac_writes;
    uint8_t wire[32];
    uint32_t v[3] = {seq, 7777, 1};
    size_t n = build(HBFW_COMMAND, v, 3, wire);
    int flips = 0;
    for (size_t i = 0; i + 1 < n; i++) {
        for (int b = 0; b < 8; b++) {
            uint8_t bad[32];
            memcpy(bad, wire, n);
            bad[i] ^= (uint8_t)(1u << b);
            hbfw_sil_feed(&sil, bad, n);
            uint8_t z = 0;
            hbfw_sil_feed(&sil, &z, 1);
            flips++;
        }
    }
    tick_sample();
    CHECK_EQ(IO.dac, 0);
    CHECK_EQ(IO.enable, 0);
    CHECK_EQ(IO.dac_writes, writes); /* the DAC was not touched at all */
    uint32_t c[HBFW_N_COUNTERS];
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK(c[HBFW_RX_BAD_CRC] + c[HBFW_RX_BAD_COBS] + c[HBFW_RX_TRUNCATED] + c[HBFW_RX_OVERSIZE] >= (uint32_t)flips);
    CHECK_EQ(c[HBFW_CMD_ON_TIME] + c[HBFW_CMD_LATE], 0);
    CHECK(got[0].v[SAMPLE_STATUS] & HBFW_ST_RX_ERROR);
    /* oversize and unknown type */
    uint8_t junk[300];
    memset(junk, 0x55, sizeof junk);
    hbfw_sil_feed(&sil, junk, sizeof junk);
    uint8_t z = 0;
    hbfw_sil_feed(&sil, &z, 1);
    uint8_t unk[16];
    uint8_t p[3] = {0x42, 0, 0};
    size_t un = hbfw_frame(p, 3, unk);
    hbfw_sil_feed(&sil, unk, un);
    hbfw_sil_counters(&sil, c, HBFW_N_COUNTERS);
    CHECK_EQ(c[HBFW_RX_OVERSIZE], 1);
    CHECK_EQ(c[HBFW_RX_UNKNOWN_TYPE], 1);
    drain();
    CHECK_EQ(ngot, 1);
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_UNKNOWN_TYPE);
}

static void test_fault_line_latches(void)
{
    connect_and_stream(0, 0);
    uint32_t seq = tick_sample()->v[SAMPLE_SEQ];
    send_cmd(seq, 1500, 1);
    seq = tick_sample()->v[SAMPLE_SEQ];
    CHECK_EQ(IO.enable, 1);
    IO.estop = 1;
    send_cmd(seq, 1500, 1);
    tick();
    CHECK_EQ(IO.dac, 0);
    CHECK_EQ(IO.enable, 0);
    CHECK_EQ(got[0].type, HBFW_ERROR);
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_FAULT_LINE);
    const hbfw_msg_t *s = find(HBFW_SAMPLE);
    CHECK(s != NULL);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_ESTOP);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_FAULT_LATCHED);
    send_req(HBFW_ARM, 3);
    drain();
    CHECK_EQ(got[0].v[ERROR_CODE], HBFW_ERR_LINES_ASSERTED);
    IO.estop = 0;
    tick_sample();
    CHECK(got[0].v[SAMPLE_STATUS] & HBFW_ST_FAULT_LATCHED); /* still latched */
    send_req(HBFW_ARM, 4);
    drain();
    CHECK_EQ(got[0].type, HBFW_ACK);
    CHECK_EQ(FW.counters[HBFW_FAULT_TRIPS], 1);
}

static void test_stop_and_hello_make_outputs_safe(void)
{
    connect_and_stream(0, 0);
    uint32_t seq = tick_sample()->v[SAMPLE_SEQ];
    send_cmd(seq, 900, 1);
    tick_sample();
    CHECK_EQ(IO.enable, 1);
    send_req(HBFW_STOP, 8);
    drain();
    CHECK_EQ(IO.enable, 0);
    CHECK_EQ(IO.dac, 0);
    CHECK_EQ(IO.ticking, 0);
    CHECK_EQ(got[0].type, HBFW_ACK);
    CHECK_EQ(got[0].v[ACK_STATE], HBFW_CONFIGURED);
    hbfw_tick(&FW); /* a stray tick after STOP sends nothing */
    drain();
    CHECK_EQ(ngot, 0);
    send_req(HBFW_START, 9);
    drain();
    uint32_t next = got[0].v[ACK_NEXT_SEQ];
    CHECK_EQ(next, seq + 2); /* sequence numbers continue across sessions */
    seq = tick_sample()->v[SAMPLE_SEQ];
    send_cmd(seq, 900, 1);
    tick_sample();
    CHECK_EQ(IO.enable, 1);
    uint32_t hello[3] = {1, HBFW_PROTO_MAJOR, 0};
    send_frame(HBFW_HELLO, hello, 3);
    drain();
    CHECK_EQ(IO.enable, 0);
    CHECK_EQ(hbfw_sil_state(&sil), HBFW_IDLE);
}

static void test_edge_stale(void)
{
    connect_and_stream(0, 0);
    IO.no_edge = 0;
    IO.edge_t = IO.timer + 10;
    IO.edge_count = 3;
    IO.count = 3;
    const hbfw_msg_t *s = tick_sample();
    CHECK(!(s->v[SAMPLE_STATUS] & HBFW_ST_EDGE_STALE));
    /* no new edge for more than 2^31 ticks (26.8 s at 80 MHz): stale, although t wrapped */
    for (int k = 0; k < 27000; k++) {
        IO.timer += PERIOD;
        hbfw_tick(&FW);
        uint8_t buf[256];
        (void)hbfw_sil_drain(&sil, buf, sizeof buf);
        send_req(HBFW_ARM, 1); /* keep the watchdog from mattering */
        (void)hbfw_sil_drain(&sil, buf, sizeof buf);
    }
    s = tick_sample();
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_EDGE_STALE);
    IO.edge_t = IO.timer + PERIOD - 5; /* a new edge */
    s = tick_sample();
    CHECK(!(s->v[SAMPLE_STATUS] & HBFW_ST_EDGE_STALE));
}

static void test_tx_overflow_is_counted(void)
{
    connect_and_stream(0, 0);
    for (int k = 0; k < 100; k++) { /* nobody drains: 35 bytes per sample into 1024 */
        IO.timer += PERIOD;
        hbfw_tick(&FW);
        send_req(HBFW_ARM, 1);
    }
    CHECK(FW.counters[HBFW_TX_DROPPED] > 0);
    drain();
    CHECK(ngot > 0);
    tick();
    const hbfw_msg_t *s = find(HBFW_SAMPLE);
    CHECK(s != NULL);
    CHECK(s->v[SAMPLE_STATUS] & HBFW_ST_TX_DROPPED);
}

int main(void)
{
    test_crc();
    test_cobs();
    test_layouts_and_documented_frame();
    test_handshake();
    test_version_mismatch();
    test_config_validation();
    test_streaming_and_command_at_next_tick();
    test_late_missing_out_of_order();
    test_watchdog_trips_and_latches();
    test_bad_crc_never_reaches_the_dac();
    test_fault_line_latches();
    test_stop_and_hello_make_outputs_safe();
    test_edge_stale();
    test_tx_overflow_is_counted();
    printf("%d checks, %d failures\n", checks, failures);
    return failures ? EXIT_FAILURE : EXIT_SUCCESS;
}
