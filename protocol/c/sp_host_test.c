/*
 * Host-side glue for testing and timing the C reference from Python (ctypes): not part of
 * the reference a board links. Messages are written as one text line each, the fields in the
 * order of docs/protocol.md's tables, so Python can compare them with its own decoder.
 */
#include <stdio.h>
#include <string.h>

#include "stabplat_protocol.h"

typedef struct {
    char *out;
    size_t cap, used;
    unsigned long samples;
} sink;

static void emit(sink *s, const char *fmt, unsigned long a, unsigned long b, unsigned long c)
{
    int n;
    if (s->out == NULL || s->used >= s->cap)
        return;
    n = snprintf(s->out + s->used, s->cap - s->used, fmt, a, b, c);
    if (n > 0)
        s->used += (size_t)n;
}

static void emit_signed(sink *s, long v)
{
    int n;
    if (s->out == NULL || s->used >= s->cap)
        return;
    n = snprintf(s->out + s->used, s->cap - s->used, " %ld", v);
    if (n > 0)
        s->used += (size_t)n;
}

static void write_message(void *context, const sp_message *m)
{
    sink *s = (sink *)context;
    size_t k, j;
    if (m->rejected) {
        emit(s, "R %lu %lu %lu\n", m->type, m->seq, m->rejected);
        return;
    }
    emit(s, "M %lu %lu", m->type, m->seq, 0);
    switch (m->type) {
    case SP_TELEMETRY: {
        const sp_telemetry *t = &m->u.telemetry;
        s->samples += t->n;
        for (k = 0; k < t->n; k++) {
            const sp_sample *q = &t->samples[k];
            emit(s, " %lu", (t->t0 + (unsigned long)k * t->period) & 0xFFFFFFFFuL, 0, 0);
            for (j = 0; j < 9; j++)
                emit(s, " %lu", q->adc[j], 0, 0);
            for (j = 0; j < 3; j++)
                emit(s, " %lu", q->encoder[j], 0, 0);
            for (j = 0; j < 3; j++)
                emit_signed(s, q->motor[j]);
            emit(s, " %lu;", t->batch_status | q->s, 0, 0);
        }
        break;
    }
    case SP_STATUS: {
        const sp_status *t = &m->u.status;
        emit(s, " %lu %lu %lu", t->ticks, t->faults, t->loop_overruns);
        emit(s, " %lu", t->supply_mv, 0, 0);
        emit_signed(s, t->temperature);
        emit(s, " %lu %lu %lu", t->sample_rate_hz, t->heartbeat_age_ms, t->mode);
        emit(s, " %lu %lu %lu", t->flags, t->batch_size, t->fw_major);
        emit(s, " %lu %lu %lu", t->fw_minor, t->fw_patch, t->uptime_ms);
        emit(s, " %lu 0", t->protocol_revision, 0, 0);
        break;
    }
    case SP_ACK:
        emit(s, " %lu %lu %lu", m->u.ack.command_seq, m->u.ack.command_type, m->u.ack.result);
        emit(s, " %lu", m->u.ack.reason, 0, 0);
        break;
    case SP_PARAM_REPORT:
    case SP_SET_PARAM:
        emit(s, " %lu %lu", m->u.set_param.param, m->u.set_param.value_bits, 0);
        break;
    case SP_SETPOINT:
        emit(s, " %lu %lu %lu", m->u.setpoint.mode, m->u.setpoint.lock, m->u.setpoint.ttl_ms);
        for (j = 0; j < 3; j++)
            emit_signed(s, (long)m->u.setpoint.target[j]);
        break;
    case SP_GET_PARAM:
        emit(s, " %lu", m->u.get_param.param, 0, 0);
        break;
    case SP_HEARTBEAT:
        emit(s, " %lu", m->u.heartbeat.counter, 0, 0);
        break;
    case SP_DRIFT_CORRECTION:
        for (j = 0; j < 3; j++)
            emit_signed(s, (long)m->u.drift_correction.drift[j]);
        break;
    case SP_MODE_COMMAND:
        emit(s, " %lu", m->u.mode_command.action, 0, 0);
        break;
    case SP_ATTITUDE_REFERENCE:
        emit(s, " %lu", m->u.attitude_reference.ticks, 0, 0);
        for (j = 0; j < 4; j++)
            emit_signed(s, (long)m->u.attitude_reference.q[j]);
        emit(s, " %lu", m->u.attitude_reference.flags, 0, 0);
        break;
    case SP_GYRO_CALIBRATION:
        for (j = 0; j < 9; j++)
            emit_signed(s, (long)m->u.gyro_calibration.correction[j]);
        break;
    default:
        break;
    }
    emit(s, "\n", 0, 0, 0);
}

static void counters_out(const sp_counters *c, unsigned long *out)
{
    out[0] = c->bytes_received;
    out[1] = c->frames_ok;
    out[2] = c->crc_errors;
    out[3] = c->bytes_skipped;
    out[4] = c->frames_lost;
    out[5] = c->oversize;
    out[6] = c->unknown_type;
    out[7] = c->bad_payload;
    out[8] = c->bad_version;
    out[9] = c->frames_duplicate;
    out[10] = c->frames_reordered;
    out[11] = c->seq_resyncs;
    out[12] = c->sender_restarts;
}

static sp_decoder decoder; /* large: static, not on the stack */

/* Decode `n` octets fed `chunk` at a time (0: whole), then flush. Returns the text length. */
size_t sp_test_decode(const sp_octet *data, size_t n, size_t chunk, int receiver,
                      int report_rejected, unsigned max_payload, unsigned long *counters,
                      char *out, size_t cap)
{
    sink s;
    size_t at = 0;
    s.out = out;
    s.cap = cap;
    s.used = 0;
    s.samples = 0;
    if (cap)
        out[0] = '\0';
    sp_decoder_init(&decoder, (uint16_t)max_payload, (enum sp_receiver)receiver,
                    report_rejected, write_message, &s);
    if (chunk == 0)
        chunk = n ? n : 1;
    while (at < n) {
        size_t take = n - at < chunk ? n - at : chunk;
        sp_decoder_feed(&decoder, data + at, take);
        at += take;
    }
    sp_decoder_flush(&decoder);
    counters_out(&decoder.counters, counters);
    return s.used;
}

/* Telemetry samples in `n` octets fed `chunk` at a time (the benchmark's loop). */
unsigned long sp_test_count_samples(const sp_octet *data, size_t n, size_t chunk)
{
    sink s;
    size_t at = 0;
    memset(&s, 0, sizeof s);
    sp_decoder_init(&decoder, SP_MAX_PAYLOAD, SP_RECEIVER_HOST, 0, write_message, &s);
    while (at < n) {
        size_t take = n - at < chunk ? n - at : chunk;
        sp_decoder_feed(&decoder, data + at, take);
        at += take;
    }
    return s.samples;
}

/* Encode a frame from the wire fields in table order (telemetry: t0, period, batch_status,
 * then per sample the nine codes, s, three encoders, three motors). Returns its length. */
size_t sp_test_encode(unsigned type, unsigned seq, const long long *v, size_t nv, sp_octet *out)
{
    static sp_message m;
    size_t i, k;
    memset(&m, 0, sizeof m);
    m.type = (uint16_t)type;
    switch (type) {
    case SP_TELEMETRY:
        if (nv < 3 || (nv - 3) % 16)
            return 0;
        m.u.telemetry.t0 = (uint32_t)v[0];
        m.u.telemetry.period = (uint16_t)v[1];
        m.u.telemetry.batch_status = (uint16_t)v[2];
        m.u.telemetry.n = (uint16_t)((nv - 3) / 16);
        if (m.u.telemetry.n > SP_MAX_BATCH)
            return 0;
        for (k = 0; k < m.u.telemetry.n; k++) {
            const long long *q = v + 3 + 16 * k;
            sp_sample *s = &m.u.telemetry.samples[k];
            for (i = 0; i < 9; i++)
                s->adc[i] = (uint16_t)q[i];
            s->s = (uint16_t)q[9];
            for (i = 0; i < 3; i++) {
                s->encoder[i] = (uint16_t)q[10 + i];
                s->motor[i] = (int16_t)q[13 + i];
            }
        }
        break;
    case SP_STATUS:
        if (nv != 16)
            return 0;
        m.u.status.ticks = (uint32_t)v[0];
        m.u.status.faults = (uint32_t)v[1];
        m.u.status.loop_overruns = (uint32_t)v[2];
        m.u.status.supply_mv = (uint16_t)v[3];
        m.u.status.temperature = (int16_t)v[4];
        m.u.status.sample_rate_hz = (uint16_t)v[5];
        m.u.status.heartbeat_age_ms = (uint16_t)v[6];
        m.u.status.mode = (uint16_t)v[7];
        m.u.status.flags = (uint16_t)v[8];
        m.u.status.batch_size = (uint16_t)v[9];
        m.u.status.fw_major = (uint16_t)v[10];
        m.u.status.fw_minor = (uint16_t)v[11];
        m.u.status.fw_patch = (uint16_t)v[12];
        m.u.status.uptime_ms = (uint32_t)v[13];
        m.u.status.protocol_revision = (uint16_t)v[14];
        break;
    case SP_ACK:
        if (nv != 4)
            return 0;
        m.u.ack.command_seq = (uint16_t)v[0];
        m.u.ack.command_type = (uint16_t)v[1];
        m.u.ack.result = (uint16_t)v[2];
        m.u.ack.reason = (uint16_t)v[3];
        break;
    case SP_PARAM_REPORT:
    case SP_SET_PARAM:
        if (nv != 2)
            return 0;
        m.u.set_param.param = (uint16_t)v[0];
        m.u.set_param.value_bits = (uint32_t)v[1];
        break;
    case SP_SETPOINT:
        if (nv != 6)
            return 0;
        m.u.setpoint.mode = (uint16_t)v[0];
        m.u.setpoint.lock = (uint16_t)v[1];
        m.u.setpoint.ttl_ms = (uint16_t)v[2];
        for (i = 0; i < 3; i++)
            m.u.setpoint.target[i] = (int32_t)v[3 + i];
        break;
    case SP_GET_PARAM:
        if (nv != 1)
            return 0;
        m.u.get_param.param = (uint16_t)v[0];
        break;
    case SP_HEARTBEAT:
        if (nv != 1)
            return 0;
        m.u.heartbeat.counter = (uint32_t)v[0];
        break;
    case SP_DRIFT_CORRECTION:
        if (nv != 3)
            return 0;
        for (i = 0; i < 3; i++)
            m.u.drift_correction.drift[i] = (int32_t)v[i];
        break;
    case SP_MODE_COMMAND:
        if (nv != 1)
            return 0;
        m.u.mode_command.action = (uint16_t)v[0];
        break;
    case SP_ATTITUDE_REFERENCE:
        if (nv != 6)
            return 0;
        m.u.attitude_reference.ticks = (uint32_t)v[0];
        for (i = 0; i < 4; i++)
            m.u.attitude_reference.q[i] = (int32_t)v[1 + i];
        m.u.attitude_reference.flags = (uint16_t)v[5];
        break;
    case SP_GYRO_CALIBRATION:
        if (nv != 9)
            return 0;
        for (i = 0; i < 9; i++)
            m.u.gyro_calibration.correction[i] = (int16_t)v[i];
        break;
    default:
        return 0;
    }
    return sp_encode_frame(&m, (uint16_t)seq, out);
}
