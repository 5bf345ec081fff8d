/* hapticbox device protocol 1.0: framing and frame layouts. */
#include "hbfw_wire.h"

uint16_t hbfw_crc16(const uint8_t *data, size_t n, uint16_t crc)
{
    for (size_t i = 0; i < n; i++) {
        crc = (uint16_t)(crc ^ ((uint16_t)data[i] << 8));
        for (int b = 0; b < 8; b++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

size_t hbfw_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst)
{
    size_t code_pos = 0;
    size_t pos = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (src[i] == 0) {
            dst[code_pos] = code;
            code_pos = pos++;
            code = 1;
        } else {
            dst[pos++] = src[i];
            code++;
            if (code == 0xFF && i + 1 != n) {
                dst[code_pos] = code;
                code_pos = pos++;
                code = 1;
            }
        }
    }
    dst[code_pos] = code;
    return pos;
}

int hbfw_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t i = 0;
    size_t o = 0;
    while (i < n) {
        uint8_t code = src[i++];
        if (code == 0) {
            return -1;
        }
        size_t k = (size_t)code - 1u;
        if (i + k > n || o + k > cap) {
            return -1;
        }
        for (size_t j = 0; j < k; j++) {
            uint8_t b = src[i + j];
            if (b == 0) {
                return -1;
            }
            dst[o++] = b;
        }
        i += k;
        if (code != 0xFF && i < n) {
            if (o >= cap) {
                return -1;
            }
            dst[o++] = 0;
        }
    }
    return (int)o;
}

const char *hbfw_layout(uint8_t type)
{
    switch (type) {
    case HBFW_HELLO: return "HBB";
    case HBFW_CONFIG: return "HIIB";
    case HBFW_START:
    case HBFW_STOP:
    case HBFW_ARM:
    case HBFW_STATS_REQUEST: return "H";
    case HBFW_COMMAND: return "IhB";
    case HBFW_INFO: return "HBBBBBsIBIIIBiBiiiiH";
    case HBFW_ACK: return "HBBHI";
    case HBFW_SAMPLE: return "IIiIiHHhI";
    case HBFW_WATCHDOG: return "IIIIII";
    case HBFW_STATS: return "HBHIIIIIIIIIIIIIIII";
    case HBFW_ERROR: return "HBBI";
    default: return NULL;
    }
}

static size_t field_size(char c)
{
    switch (c) {
    case 'B': return 1;
    case 'H':
    case 'h': return 2;
    case 'I':
    case 'i': return 4;
    case 's': return 8;
    default: return 0;
    }
}

size_t hbfw_payload_size(uint8_t type)
{
    const char *l = hbfw_layout(type);
    if (l == NULL) {
        return 0;
    }
    size_t n = 1;
    for (; *l; l++) {
        n += field_size(*l);
    }
    return n;
}

int hbfw_extensible(uint8_t type)
{
    return type == HBFW_INFO || type == HBFW_STATS;
}

void hbfw_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

void hbfw_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

uint16_t hbfw_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (uint16_t)(p[1] << 8));
}

uint32_t hbfw_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

int32_t hbfw_sdiff(uint32_t a, uint32_t b)
{
    uint32_t d = a - b;
    if (d < 0x80000000u) {
        return (int32_t)d;
    }
    return -(int32_t)(~d) - 1;
}

size_t hbfw_pack(const hbfw_msg_t *m, uint8_t *out)
{
    const char *l = hbfw_layout(m->type);
    if (l == NULL) {
        return 0;
    }
    size_t n = 0;
    out[n++] = m->type;
    for (size_t f = 0; l[f]; f++) {
        uint32_t v = m->v[f];
        switch (l[f]) {
        case 'B': out[n] = (uint8_t)(v & 0xFFu); n += 1; break;
        case 'H':
        case 'h': hbfw_put_u16(out + n, (uint16_t)(v & 0xFFFFu)); n += 2; break;
        case 'I':
        case 'i': hbfw_put_u32(out + n, v); n += 4; break;
        case 's':
            for (size_t j = 0; j < 8; j++) {
                out[n + j] = m->text[j];
            }
            n += 8;
            break;
        default: return 0;
        }
    }
    return n;
}

enum hbfw_unpack_result hbfw_unpack(const uint8_t *payload, size_t n, hbfw_msg_t *m)
{
    if (n < 1) {
        return HBFW_UNPACK_SHORT;
    }
    const char *l = hbfw_layout(payload[0]);
    if (l == NULL) {
        return HBFW_UNPACK_UNKNOWN;
    }
    size_t want = hbfw_payload_size(payload[0]);
    if (n < want) {
        return HBFW_UNPACK_SHORT;
    }
    if (n > want && !hbfw_extensible(payload[0])) {
        return HBFW_UNPACK_LONG;
    }
    m->type = payload[0];
    size_t p = 1;
    for (size_t f = 0; l[f]; f++) {
        uint32_t v = 0;
        switch (l[f]) {
        case 'B': v = payload[p]; p += 1; break;
        case 'H': v = hbfw_get_u16(payload + p); p += 2; break;
        case 'h': {
            uint16_t u = hbfw_get_u16(payload + p);
            v = (u & 0x8000u) ? (0xFFFF0000u | u) : u; /* sign-extend */
            p += 2;
            break;
        }
        case 'I':
        case 'i': v = hbfw_get_u32(payload + p); p += 4; break;
        case 's':
            for (size_t j = 0; j < 8; j++) {
                m->text[j] = payload[p + j];
            }
            p += 8;
            break;
        default: return HBFW_UNPACK_UNKNOWN;
        }
        m->v[f] = v;
    }
    return HBFW_UNPACK_OK;
}

size_t hbfw_frame(const uint8_t *payload, size_t n, uint8_t *wire)
{
    uint8_t raw[HBFW_MAX_PAYLOAD + 2u];
    if (n == 0 || n > HBFW_MAX_PAYLOAD) {
        return 0;
    }
    for (size_t i = 0; i < n; i++) {
        raw[i] = payload[i];
    }
    hbfw_put_u16(raw + n, hbfw_crc16(payload, n, 0xFFFFu));
    size_t m = hbfw_cobs_encode(raw, n + 2u, wire);
    wire[m] = 0;
    return m + 1u;
}
