/*
 * hapticbox device protocol 1.0: framing (COBS, CRC-16/CCITT-FALSE) and the
 * frame layouts (docs/device-protocol.md). Portable C11, no allocation, no
 * floating point.
 */
#ifndef HBFW_WIRE_H
#define HBFW_WIRE_H

#include <stddef.h>
#include <stdint.h>

#define HBFW_PROTO_MAJOR 1u
#define HBFW_PROTO_MINOR 0u

/* the largest payload (type byte .. last field), bytes */
#define HBFW_MAX_PAYLOAD 252u
/* the largest COBS-encoded frame without its 0x00 delimiter, bytes */
#define HBFW_MAX_ENCODED (HBFW_MAX_PAYLOAD + 2u + 1u)
/* the most fields (after the type byte) any frame has */
#define HBFW_MAX_FIELDS 20u
/* cmd_seq when no command has been applied */
#define HBFW_NO_COMMAND 0xFFFFFFFFu

enum hbfw_type {
    HBFW_HELLO = 0x01,
    HBFW_CONFIG = 0x02,
    HBFW_START = 0x03,
    HBFW_STOP = 0x04,
    HBFW_ARM = 0x05,
    HBFW_COMMAND = 0x06,
    HBFW_STATS_REQUEST = 0x07,
    HBFW_INFO = 0x81,
    HBFW_ACK = 0x82,
    HBFW_SAMPLE = 0x83,
    HBFW_WATCHDOG = 0x84,
    HBFW_STATS = 0x85,
    HBFW_ERROR = 0x86
};

/* field indices, in the order of the payload (and of the Python dataclasses) */
enum { HELLO_TAG, HELLO_MAJOR, HELLO_MINOR };
enum { CONFIG_TAG, CONFIG_PERIOD, CONFIG_WATCHDOG_US, CONFIG_FLAGS };
enum { REQ_TAG }; /* START, STOP, ARM, STATS_REQUEST */
enum { COMMAND_SEQ, COMMAND_DAC, COMMAND_FLAGS };
enum {
    INFO_TAG,
    INFO_PROTO_MAJOR,
    INFO_PROTO_MINOR,
    INFO_FW_MAJOR,
    INFO_FW_MINOR,
    INFO_FW_PATCH,
    INFO_BOARD,
    INFO_TIMER_HZ,
    INFO_TIMER_BITS,
    INFO_MIN_PERIOD,
    INFO_COUNTS_NUM,
    INFO_COUNTS_DEN,
    INFO_DAC_BITS,
    INFO_DAC_FS_UV,
    INFO_ADC_BITS,
    INFO_ADC_MIN_UV,
    INFO_ADC_MAX_UV,
    INFO_TORQUE_UNM_PER_V,
    INFO_TRANSDUCER_UNM_PER_V,
    INFO_CAPABILITIES
};
enum { ACK_TAG, ACK_ACKED, ACK_STATE, ACK_STATUS, ACK_NEXT_SEQ };
enum {
    SAMPLE_SEQ,
    SAMPLE_T,
    SAMPLE_COUNT,
    SAMPLE_EDGE_T,
    SAMPLE_EDGE_COUNT,
    SAMPLE_ADC,
    SAMPLE_STATUS,
    SAMPLE_DAC,
    SAMPLE_CMD_SEQ
};
enum { WD_SEQ, WD_T_ZERO, WD_T_LAST_CMD, WD_ELAPSED, WD_CMD_SEQ, WD_TICKS };
enum { STATS_TAG, STATS_STATE, STATS_STATUS, STATS_COUNTERS };
enum { ERROR_TAG, ERROR_CODE, ERROR_ABOUT, ERROR_DETAIL };

/* STATS counters, in wire order */
enum hbfw_counter {
    HBFW_RX_FRAMES,
    HBFW_RX_BAD_COBS,
    HBFW_RX_BAD_CRC,
    HBFW_RX_TRUNCATED,
    HBFW_RX_OVERSIZE,
    HBFW_RX_UNKNOWN_TYPE,
    HBFW_CMD_ON_TIME,
    HBFW_CMD_LATE,
    HBFW_CMD_MISSING,
    HBFW_CMD_OUT_OF_ORDER,
    HBFW_CMD_REJECTED,
    HBFW_WATCHDOG_TRIPS,
    HBFW_TX_DROPPED,
    HBFW_TICK_OVERRUNS,
    HBFW_SAMPLES,
    HBFW_FAULT_TRIPS,
    HBFW_N_COUNTERS
};

/* status bits (u16) */
#define HBFW_ST_ESTOP (1u << 0)
#define HBFW_ST_AMP_FAULT (1u << 1)
#define HBFW_ST_ENABLED (1u << 2)
#define HBFW_ST_WATCHDOG_LATCHED (1u << 3)
#define HBFW_ST_FAULT_LATCHED (1u << 4)
#define HBFW_ST_STREAMING (1u << 5)
#define HBFW_ST_NO_EDGE (1u << 6)
#define HBFW_ST_EDGE_STALE (1u << 7)
#define HBFW_ST_CMD_NEW (1u << 8)
#define HBFW_ST_CMD_MISSING (1u << 9)
#define HBFW_ST_CMD_LATE (1u << 10)
#define HBFW_ST_TX_DROPPED (1u << 11)
#define HBFW_ST_RX_ERROR (1u << 12)
#define HBFW_ST_CONNECTED (1u << 13)

/* error codes */
enum hbfw_error {
    HBFW_ERR_VERSION_MISMATCH = 1,
    HBFW_ERR_NOT_CONNECTED = 2,
    HBFW_ERR_BAD_STATE = 3,
    HBFW_ERR_BAD_CONFIG = 4,
    HBFW_ERR_LINES_ASSERTED = 5,
    HBFW_ERR_UNKNOWN_TYPE = 6,
    HBFW_ERR_BAD_LENGTH = 7,
    HBFW_ERR_FAULT_LINE = 8
};

#define HBFW_CONFIG_DROP_LATE 1u

/* capability bits */
#define HBFW_CAP_EDGE_CAPTURE (1u << 0)
#define HBFW_CAP_ADC (1u << 1)
#define HBFW_CAP_ENABLE (1u << 2)
#define HBFW_CAP_ESTOP (1u << 3)
#define HBFW_CAP_AMP_FAULT (1u << 4)

/* one frame, decoded: every field as a u32 (signed fields two's complement),
 * the 8-byte board name of INFO in text (its v[] slot is unused) */
typedef struct hbfw_msg {
    uint8_t type;
    uint32_t v[HBFW_MAX_FIELDS];
    uint8_t text[8];
} hbfw_msg_t;

/* results of hbfw_unpack */
enum hbfw_unpack_result { HBFW_UNPACK_OK = 0, HBFW_UNPACK_UNKNOWN = 1, HBFW_UNPACK_SHORT = 2, HBFW_UNPACK_LONG = 3 };

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out);
 * pass 0xFFFF as crc to start, a previous result to continue */
uint16_t hbfw_crc16(const uint8_t *data, size_t n, uint16_t crc);

/* COBS-encode src[0..n) into dst (room for n + n/254 + 1 bytes), no delimiter;
 * returns the encoded length */
size_t hbfw_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst);

/* COBS-decode src[0..n) (no delimiter) into dst of cap bytes; returns the
 * decoded length, or -1 if src is not valid COBS or does not fit */
int hbfw_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/* the field layout of a frame type after its type byte, one character per
 * field: B u8, H u16, I u32, h i16, i i32, s 8 bytes of text; NULL if unknown */
const char *hbfw_layout(uint8_t type);

/* the payload size of a type (type byte included), 0 if unknown */
size_t hbfw_payload_size(uint8_t type);

/* INFO and STATS may be longer in a later minor version */
int hbfw_extensible(uint8_t type);

/* write m's payload (type byte and fields) into out (HBFW_MAX_PAYLOAD bytes);
 * returns its length, 0 for an unknown type */
size_t hbfw_pack(const hbfw_msg_t *m, uint8_t *out);

/* read a payload (CRC already checked and removed) into m */
enum hbfw_unpack_result hbfw_unpack(const uint8_t *payload, size_t n, hbfw_msg_t *m);

/* wrap a payload into a wire frame: COBS(payload + CRC LE) + 0x00 into wire
 * (room for n + 4 bytes); returns the wire length, 0 if n is 0 or too long */
size_t hbfw_frame(const uint8_t *payload, size_t n, uint8_t *wire);

/* little-endian helpers */
void hbfw_put_u16(uint8_t *p, uint16_t v);
void hbfw_put_u32(uint8_t *p, uint32_t v);
uint16_t hbfw_get_u16(const uint8_t *p);
uint32_t hbfw_get_u32(const uint8_t *p);

/* signed difference a - b of two wrapping u32 counters, without
 * implementation-defined conversions */
int32_t hbfw_sdiff(uint32_t a, uint32_t b);

#endif
