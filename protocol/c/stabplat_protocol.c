/*
 * stabplat board link, C reference implementation: see stabplat_protocol.h and
 * docs/protocol.md. Every rule below names the section it implements.
 */
#include "stabplat_protocol.h"

#include <string.h>

#define OCTET(x) ((sp_octet)((x) & 0xFFu))
#define SYNC0 0xA5u
#define SYNC1 0x5Au

/* --- little-endian fields (§1): explicit shifts, never a cast of a struct ------------------- */

static uint32_t get_u8(const sp_octet *p) { return (uint32_t)(p[0] & 0xFFu); }
static uint32_t get_u16(const sp_octet *p) { return get_u8(p) | get_u8(p + 1) << 8; }
static uint32_t get_u32(const sp_octet *p) { return get_u16(p) | get_u16(p + 2) << 16; }
static int32_t get_i16(const sp_octet *p)
{
    uint32_t v = get_u16(p);
    return v >= 0x8000u ? (int32_t)v - 0x10000L : (int32_t)v;
}
static int32_t get_i32(const sp_octet *p)
{
    uint32_t v = get_u32(p);
    return v >= 0x80000000uL ? -(int32_t)(~v) - 1 : (int32_t)v;
}
static void put_u8(sp_octet *p, uint32_t v) { p[0] = OCTET(v); }
static void put_u16(sp_octet *p, uint32_t v) { p[0] = OCTET(v); p[1] = OCTET(v >> 8); }
static void put_u32(sp_octet *p, uint32_t v) { put_u16(p, v & 0xFFFFu); put_u16(p + 2, v >> 16); }
static void put_i32(sp_octet *p, int32_t v) { put_u32(p, (uint32_t)v); }

/* --- CRC-16/CCITT-FALSE (§3) ---------------------------------------------------------------- */

static uint16_t crc_table[256];
static int crc_ready;

static void crc_init(void)
{
    uint32_t n, k, crc;
    for (n = 0; n < 256; n++) {
        crc = n << 8;
        for (k = 0; k < 8; k++)
            crc = (crc & 0x8000u) ? ((crc << 1) ^ 0x1021u) & 0xFFFFu : (crc << 1) & 0xFFFFu;
        crc_table[n] = (uint16_t)crc;
    }
    crc_ready = 1;
}

uint16_t sp_crc16(const sp_octet *data, size_t n)
{
    uint32_t crc = 0xFFFFu;
    size_t i;
    if (!crc_ready)
        crc_init();
    for (i = 0; i < n; i++)
        crc = ((crc << 8) ^ crc_table[((crc >> 8) ^ data[i]) & 0xFFu]) & 0xFFFFu;
    return (uint16_t)crc;
}

/* --- payloads (§7, §8): decode returns 0 or a NackReason ------------------------------------ */

static int decode_telemetry(const sp_octet *p, size_t len, sp_message *m)
{
    sp_telemetry *t = &m->u.telemetry;
    size_t k, j;
    if (len <= SP_BATCH_HEADER_SIZE || (len - SP_BATCH_HEADER_SIZE) % SP_SAMPLE_SIZE)
        return SP_BAD_LENGTH;
    t->n = (uint16_t)((len - SP_BATCH_HEADER_SIZE) / SP_SAMPLE_SIZE);
    t->t0 = get_u32(p);
    t->period = (uint16_t)get_u16(p + 4);
    t->batch_status = (uint16_t)(get_u16(p + 6) & 0x0FF0u); /* reserved bits ignored */
    if (((t->batch_status >> 4) & 7u) > 5u || (t->period == 0 && t->n > 1))
        return SP_BAD_VALUE; /* §5: an undefined mode, or N > 1 samples at one tick */
    for (k = 0; k < t->n; k++) {
        const sp_octet *q = p + SP_BATCH_HEADER_SIZE + k * SP_SAMPLE_SIZE;
        sp_sample *s = &t->samples[k];
        for (j = 0; j < 4; j++) { /* codes two per 3 octets, low code first (§7.1) */
            s->adc[2 * j] = (uint16_t)(get_u8(q + 3 * j) | (get_u8(q + 3 * j + 1) & 0xFu) << 8);
            s->adc[2 * j + 1] = (uint16_t)(get_u8(q + 3 * j + 1) >> 4 | get_u8(q + 3 * j + 2) << 4);
        }
        s->adc[8] = (uint16_t)(get_u8(q + 12) | (get_u8(q + 13) & 0xFu) << 8);
        s->s = (uint16_t)(get_u8(q + 13) >> 4);
        for (j = 0; j < 3; j++) {
            s->encoder[j] = (uint16_t)get_u16(q + 14 + 2 * j);
            s->motor[j] = (int16_t)get_i16(q + 20 + 2 * j);
        }
    }
    return 0;
}

static size_t encode_telemetry(const sp_message *m, sp_octet *p)
{
    const sp_telemetry *t = &m->u.telemetry;
    size_t k, j;
    if (t->n < 1 || t->n > SP_MAX_BATCH || (t->period == 0 && t->n > 1)
        || (t->batch_status & 0xF00Fu) || ((t->batch_status >> 4) & 7u) > 5u)
        return 0;
    put_u32(p, t->t0);
    put_u16(p + 4, t->period);
    put_u16(p + 6, t->batch_status);
    for (k = 0; k < t->n; k++) {
        sp_octet *q = p + SP_BATCH_HEADER_SIZE + k * SP_SAMPLE_SIZE;
        const sp_sample *s = &t->samples[k];
        for (j = 0; j < 9; j++)
            if (s->adc[j] > 0x0FFFu)
                return 0;
        if (s->s > 0xFu)
            return 0;
        for (j = 0; j < 4; j++) {
            uint32_t a = s->adc[2 * j], b = s->adc[2 * j + 1];
            put_u8(q + 3 * j, a);
            put_u8(q + 3 * j + 1, a >> 8 | (b & 0xFu) << 4);
            put_u8(q + 3 * j + 2, b >> 4);
        }
        put_u8(q + 12, s->adc[8]);
        put_u8(q + 13, (uint32_t)s->adc[8] >> 8 | (uint32_t)s->s << 4);
        for (j = 0; j < 3; j++) {
            put_u16(q + 14 + 2 * j, s->encoder[j]);
            put_u16(q + 20 + 2 * j, (uint32_t)(int32_t)s->motor[j] & 0xFFFFu);
        }
    }
    return SP_BATCH_HEADER_SIZE + (size_t)t->n * SP_SAMPLE_SIZE;
}

static int decode_status(const sp_octet *p, size_t len, sp_message *m)
{
    sp_status *s = &m->u.status;
    (void)len;
    s->ticks = get_u32(p);
    s->faults = get_u32(p + 4) & 0x7FFu; /* fault bits 11..31 reserved: ignored */
    s->loop_overruns = get_u32(p + 8);
    s->supply_mv = (uint16_t)get_u16(p + 12);
    s->temperature = (int16_t)get_i16(p + 14);
    s->sample_rate_hz = (uint16_t)get_u16(p + 16);
    s->heartbeat_age_ms = (uint16_t)get_u16(p + 18);
    s->mode = (uint16_t)get_u8(p + 20);
    s->flags = (uint16_t)(get_u8(p + 21) & 1u); /* bits 1..7 reserved */
    s->batch_size = (uint16_t)get_u8(p + 22);
    s->fw_major = (uint16_t)get_u8(p + 23);
    s->fw_minor = (uint16_t)get_u8(p + 24);
    s->fw_patch = (uint16_t)get_u8(p + 25);
    s->uptime_ms = get_u32(p + 26);
    s->protocol_revision = (uint16_t)get_u8(p + 30);
    return s->mode > 5u ? SP_BAD_VALUE : 0;
}

static size_t encode_status(const sp_message *m, sp_octet *p)
{
    const sp_status *s = &m->u.status;
    if (s->mode > 5u || (s->faults & ~0x7FFuL) || s->flags > 1u)
        return 0;
    put_u32(p, s->ticks);
    put_u32(p + 4, s->faults);
    put_u32(p + 8, s->loop_overruns);
    put_u16(p + 12, s->supply_mv);
    put_u16(p + 14, (uint32_t)(int32_t)s->temperature & 0xFFFFu);
    put_u16(p + 16, s->sample_rate_hz);
    put_u16(p + 18, s->heartbeat_age_ms);
    put_u8(p + 20, s->mode);
    put_u8(p + 21, s->flags);
    put_u8(p + 22, s->batch_size);
    put_u8(p + 23, s->fw_major);
    put_u8(p + 24, s->fw_minor);
    put_u8(p + 25, s->fw_patch);
    put_u32(p + 26, s->uptime_ms);
    put_u8(p + 30, s->protocol_revision);
    put_u8(p + 31, 0); /* reserved */
    return 32;
}

static int decode_ack(const sp_octet *p, size_t len, sp_message *m)
{
    sp_ack *a = &m->u.ack;
    (void)len;
    a->command_seq = (uint16_t)get_u16(p);
    a->command_type = (uint16_t)get_u8(p + 2);
    a->result = (uint16_t)get_u8(p + 3);
    a->reason = (uint16_t)get_u8(p + 4); /* unknown reasons pass as numbers (§5) */
    return a->result > 1u ? SP_BAD_VALUE : 0;
}

static size_t encode_ack(const sp_message *m, sp_octet *p)
{
    const sp_ack *a = &m->u.ack;
    if (a->result > 1u)
        return 0;
    put_u16(p, a->command_seq);
    put_u8(p + 2, a->command_type);
    put_u8(p + 3, a->result);
    put_u8(p + 4, a->reason);
    return 5;
}

static int decode_param_value(const sp_octet *p, size_t len, sp_message *m)
{
    sp_param_value *v = &m->u.set_param; /* param_report shares the layout */
    (void)len;
    v->param = (uint16_t)get_u16(p);
    v->value_bits = get_u32(p + 2);
    return 0;
}

static size_t encode_param_value(const sp_message *m, sp_octet *p)
{
    const sp_param_value *v = &m->u.set_param;
    put_u16(p, v->param);
    put_u32(p + 2, v->value_bits);
    return 6;
}

static int decode_setpoint(const sp_octet *p, size_t len, sp_message *m)
{
    sp_setpoint *s = &m->u.setpoint;
    size_t i;
    (void)len;
    s->mode = (uint16_t)get_u8(p);
    s->lock = (uint16_t)get_u8(p + 1);
    s->ttl_ms = (uint16_t)get_u16(p + 2);
    for (i = 0; i < 3; i++)
        s->target[i] = get_i32(p + 4 + 4 * i);
    return (s->mode > 3u || (s->lock & 0xF8u)) ? SP_BAD_VALUE : 0; /* lock 3..7 must be 0 */
}

static size_t encode_setpoint(const sp_message *m, sp_octet *p)
{
    const sp_setpoint *s = &m->u.setpoint;
    size_t i;
    if (s->mode > 3u || (s->lock & ~0x07u))
        return 0;
    put_u8(p, s->mode);
    put_u8(p + 1, s->lock);
    put_u16(p + 2, s->ttl_ms);
    for (i = 0; i < 3; i++)
        put_i32(p + 4 + 4 * i, s->target[i]);
    return 16;
}

static int decode_get_param(const sp_octet *p, size_t len, sp_message *m)
{
    (void)len;
    m->u.get_param.param = (uint16_t)get_u16(p);
    return 0;
}

static size_t encode_get_param(const sp_message *m, sp_octet *p)
{
    put_u16(p, m->u.get_param.param);
    return 2;
}

static int decode_heartbeat(const sp_octet *p, size_t len, sp_message *m)
{
    (void)len;
    m->u.heartbeat.counter = get_u32(p);
    return 0;
}

static size_t encode_heartbeat(const sp_message *m, sp_octet *p)
{
    put_u32(p, m->u.heartbeat.counter);
    return 4;
}

static int decode_drift(const sp_octet *p, size_t len, sp_message *m)
{
    size_t i;
    (void)len;
    for (i = 0; i < 3; i++)
        m->u.drift_correction.drift[i] = get_i32(p + 4 * i);
    return 0;
}

static size_t encode_drift(const sp_message *m, sp_octet *p)
{
    size_t i;
    for (i = 0; i < 3; i++)
        put_i32(p + 4 * i, m->u.drift_correction.drift[i]);
    return 12;
}

static int decode_mode_command(const sp_octet *p, size_t len, sp_message *m)
{
    (void)len;
    m->u.mode_command.action = (uint16_t)get_u8(p);
    return (m->u.mode_command.action < 1u || m->u.mode_command.action > 4u) ? SP_BAD_VALUE : 0;
}

static size_t encode_mode_command(const sp_message *m, sp_octet *p)
{
    if (m->u.mode_command.action < 1u || m->u.mode_command.action > 4u)
        return 0;
    put_u8(p, m->u.mode_command.action);
    return 1;
}

static int decode_attitude_reference(const sp_octet *p, size_t len, sp_message *m)
{
    size_t i;
    (void)len;
    m->u.attitude_reference.ticks = get_u32(p);
    for (i = 0; i < 4; i++)
        m->u.attitude_reference.q[i] = get_i32(p + 4 + 4 * i);
    m->u.attitude_reference.flags = (uint16_t)get_u8(p + 20);
    return (m->u.attitude_reference.flags & ~1u) ? SP_BAD_VALUE : 0;
}

static size_t encode_attitude_reference(const sp_message *m, sp_octet *p)
{
    size_t i;
    if (m->u.attitude_reference.flags & ~1u)
        return 0;
    put_u32(p, m->u.attitude_reference.ticks);
    for (i = 0; i < 4; i++)
        put_i32(p + 4 + 4 * i, m->u.attitude_reference.q[i]);
    put_u8(p + 20, m->u.attitude_reference.flags);
    return 21;
}

static int decode_gyro_calibration(const sp_octet *p, size_t len, sp_message *m)
{
    size_t i;
    (void)len;
    for (i = 0; i < 9; i++)
        m->u.gyro_calibration.correction[i] = (int16_t)get_i16(p + 2 * i);
    return 0;
}

static size_t encode_gyro_calibration(const sp_message *m, sp_octet *p)
{
    size_t i;
    for (i = 0; i < 9; i++)
        put_u16(p + 2 * i, (uint32_t)(uint16_t)m->u.gyro_calibration.correction[i]);
    return 18;
}

/* The message table (§6): type, payload length (0: variable, checked by decode), codecs. */
typedef struct {
    uint16_t type;
    uint16_t length;
    int (*decode)(const sp_octet *payload, size_t length, sp_message *m);
    size_t (*encode)(const sp_message *m, sp_octet *payload);
} sp_message_desc;

static const sp_message_desc sp_messages[] = {
    {SP_TELEMETRY, 0, decode_telemetry, encode_telemetry},
    {SP_STATUS, 32, decode_status, encode_status},
    {SP_ACK, 5, decode_ack, encode_ack},
    {SP_PARAM_REPORT, 6, decode_param_value, encode_param_value},
    {SP_SETPOINT, 16, decode_setpoint, encode_setpoint},
    {SP_SET_PARAM, 6, decode_param_value, encode_param_value},
    {SP_GET_PARAM, 2, decode_get_param, encode_get_param},
    {SP_HEARTBEAT, 4, decode_heartbeat, encode_heartbeat},
    {SP_DRIFT_CORRECTION, 12, decode_drift, encode_drift},
    {SP_MODE_COMMAND, 1, decode_mode_command, encode_mode_command},
    {SP_ATTITUDE_REFERENCE, 21, decode_attitude_reference, encode_attitude_reference},
    {SP_GYRO_CALIBRATION, 18, decode_gyro_calibration, encode_gyro_calibration},
};

static const sp_message_desc *find_message(uint32_t type)
{
    size_t i;
    for (i = 0; i < sizeof sp_messages / sizeof sp_messages[0]; i++)
        if (sp_messages[i].type == type)
            return &sp_messages[i];
    return NULL;
}

size_t sp_encode_payload(const sp_message *m, sp_octet *payload)
{
    const sp_message_desc *desc = find_message(m->type);
    return desc == NULL ? 0 : desc->encode(m, payload);
}

size_t sp_encode_frame(const sp_message *m, uint16_t seq, sp_octet *out)
{
    size_t length = sp_encode_payload(m, out + SP_HEADER_SIZE);
    uint16_t crc;
    if (length == 0 || length > SP_MAX_PAYLOAD)
        return 0;
    put_u8(out, SYNC0);
    put_u8(out + 1, SYNC1);
    put_u8(out + 2, SP_PROTOCOL_VERSION);
    put_u8(out + 3, m->type);
    put_u16(out + 4, seq);
    put_u16(out + 6, (uint32_t)length);
    crc = sp_crc16(out + 2, SP_HEADER_SIZE - 2 + length);
    put_u16(out + SP_HEADER_SIZE + length, crc);
    return SP_HEADER_SIZE + length + SP_CRC_SIZE;
}

/* --- sequence accounting (§4) ------------------------------------------------------------------ */

static uint32_t popcount32(uint32_t v)
{
    uint32_t n = 0;
    while (v) {
        v &= v - 1;
        n++;
    }
    return n;
}

#define WINDOW_FULL 0xFFFFFFFFuL

static void close_window(sp_decoder *d)
{
    d->counters.frames_lost += SP_WINDOW - popcount32(d->window);
    d->window = WINDOW_FULL;
}

static void start_history(sp_decoder *d, uint32_t seq)
{
    d->has_history = 1;
    d->window = WINDOW_FULL;
    d->next_seq = (uint16_t)((seq + 1) & 0xFFFFu);
}

/* uptime: the STATUS's uptime_ms, or has_uptime 0 for other frames. */
static void account(sp_decoder *d, uint32_t seq, int has_uptime, uint32_t uptime)
{
    uint32_t behind, ahead;
    if (d->has_history) {
        behind = (d->next_seq + 0xFFFFu - seq) & 0xFFFFu; /* rule 2 */
        if (behind < SP_WINDOW) {
            uint32_t bit = 1uL << behind;
            if (d->window & bit) {
                d->counters.frames_duplicate++;
            } else {
                d->counters.frames_reordered++;
                d->window |= bit;
            }
            return;
        }
    }
    if (has_uptime) { /* rule 3 */
        int restart = d->has_uptime && uptime < d->last_uptime;
        d->has_uptime = 1;
        d->last_uptime = uptime;
        if (restart) {
            d->counters.sender_restarts++;
            close_window(d);
            start_history(d, seq);
            return;
        }
    }
    if (!d->has_history) { /* rule 1 */
        start_history(d, seq);
        return;
    }
    ahead = (seq + 0x10000uL - d->next_seq + 1) & 0xFFFFu; /* rule 4 */
    if (ahead < 0x8000u) {
        if (ahead >= SP_WINDOW) {
            d->counters.frames_lost += SP_WINDOW - popcount32(d->window) + ahead - SP_WINDOW;
            d->window = 1;
        } else {
            d->counters.frames_lost += ahead - popcount32(d->window >> (SP_WINDOW - ahead));
            d->window = ((d->window << ahead) | 1u) & WINDOW_FULL;
        }
        d->next_seq = (uint16_t)((seq + 1) & 0xFFFFu);
        return;
    }
    d->counters.seq_resyncs++; /* rule 5 */
    close_window(d);
    start_history(d, seq);
}

/* --- the receiver (§5) ------------------------------------------------------------------------- */

void sp_decoder_init(sp_decoder *d, uint16_t max_payload, enum sp_receiver receiver,
                     int report_rejected, sp_on_message on_message, void *context)
{
    memset(d, 0, sizeof *d);
    d->max_payload = max_payload == 0 || max_payload > SP_MAX_PAYLOAD ? SP_MAX_PAYLOAD
                                                                      : max_payload;
    d->receiver = (uint16_t)receiver;
    d->report_rejected = (uint16_t)(report_rejected != 0);
    d->window = WINDOW_FULL;
    d->on_message = on_message;
    d->context = context;
}

static int travels_here(const sp_decoder *d, uint32_t type)
{
    if (d->receiver == SP_RECEIVER_HOST)
        return type < 0x80u;
    if (d->receiver == SP_RECEIVER_BOARD)
        return type >= 0x80u;
    return 1;
}

static void deliver(sp_decoder *d, const sp_octet *frame, uint32_t version, uint32_t type,
                    uint32_t seq, size_t length)
{
    const sp_message_desc *desc = find_message(type);
    sp_message *m = &d->scratch;
    int reason;
    m->type = (uint16_t)type;
    m->seq = (uint16_t)seq;
    m->rejected = 0;
    if (version != SP_PROTOCOL_VERSION) {
        reason = SP_BAD_VERSION;
        d->counters.bad_version++;
    } else if (desc == NULL || !travels_here(d, type)) {
        reason = SP_UNKNOWN_TYPE;
        d->counters.unknown_type++;
    } else if (desc->length != 0 && desc->length != length) {
        reason = SP_BAD_LENGTH;
        d->counters.bad_payload++;
    } else {
        reason = desc->decode(frame + SP_HEADER_SIZE, length, m);
        if (reason)
            d->counters.bad_payload++;
        else
            d->counters.frames_ok++;
    }
    if (reason == 0 || d->report_rejected) {
        m->rejected = (uint16_t)reason;
        if (d->on_message != NULL)
            d->on_message(d->context, m);
    }
}

/* Octets [from, to) leave the buffer unclaimed: count them, except a kept 0xA5. */
static void skip(sp_decoder *d, size_t from, size_t to)
{
    if (to > from)
        d->counters.bytes_skipped += (uint32_t)(to - from - (from < d->floor));
}

static void consume(sp_decoder *d)
{
    sp_octet *buf = d->buf;
    size_t size = d->len, pos = 0, start, end, length;
    uint32_t version, type, seq;
    for (;;) {
        for (start = pos; start + 1 < size; start++) /* rule 1 */
            if ((buf[start] & 0xFFu) == SYNC0 && (buf[start + 1] & 0xFFu) == SYNC1)
                break;
        if (start + 1 >= size) {
            size_t keep = (size > pos && (buf[size - 1] & 0xFFu) == SYNC0) ? size - 1 : size;
            skip(d, pos, keep);
            pos = keep;
            break;
        }
        skip(d, pos, start);
        pos = start;
        if (size - start < SP_HEADER_SIZE)
            break;
        length = get_u16(buf + start + 6);
        if (length > d->max_payload) { /* rule 2 */
            d->counters.oversize++;
            skip(d, start, start + 1);
            pos = start + 1;
            continue;
        }
        end = start + SP_HEADER_SIZE + length + SP_CRC_SIZE;
        if (end > size)
            break;
        if (sp_crc16(buf + start + 2, SP_HEADER_SIZE - 2 + length)
            != get_u16(buf + end - SP_CRC_SIZE)) { /* rule 3 */
            d->counters.crc_errors++;
            skip(d, start, start + 1);
            pos = start + 1;
            continue;
        }
        version = get_u8(buf + start + 2);
        type = get_u8(buf + start + 3);
        seq = get_u16(buf + start + 4);
        account(d, seq, type == SP_STATUS && length == 32 && version == SP_PROTOCOL_VERSION,
                type == SP_STATUS && length == 32 ? get_u32(buf + start + SP_HEADER_SIZE + 26) : 0);
        if ((buf[end - 1] & 0xFFu) == SYNC0) { /* rule 4: keep a final 0xA5 */
            pos = end - 1;
            d->floor = end;
        } else {
            pos = end;
        }
        deliver(d, buf + start, version, type, seq, length);
    }
    d->len = size - pos;
    memmove(buf, buf + pos, d->len * sizeof buf[0]);
    d->floor = d->floor > pos ? d->floor - pos : 0;
}

void sp_decoder_feed(sp_decoder *d, const sp_octet *data, size_t n)
{
    const size_t capacity = sizeof d->buf / sizeof d->buf[0];
    d->counters.bytes_received += (uint32_t)n;
    while (n > 0) {
        size_t room = capacity - d->len, take = n < room ? n : room;
        memcpy(d->buf + d->len, data, take * sizeof data[0]);
        d->len += take;
        data += take;
        n -= take;
        consume(d);
    }
}

void sp_decoder_flush(sp_decoder *d)
{
    while (d->len > 0) {
        if (d->floor > 0)
            d->floor--;
        else
            d->counters.bytes_skipped++;
        d->len--;
        memmove(d->buf, d->buf + 1, d->len * sizeof d->buf[0]);
        consume(d);
    }
    close_window(d);
}

void sp_decoder_reset(sp_decoder *d)
{
    d->counters.bytes_skipped += (uint32_t)(d->len - (d->floor < d->len ? d->floor : d->len));
    d->len = 0;
    d->floor = 0;
    close_window(d);
    d->has_history = 0;
}
