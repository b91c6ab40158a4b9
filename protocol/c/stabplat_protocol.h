/*
 * stabplat board link, C reference implementation (docs/protocol.md, version 1, revision 2).
 *
 * Both ends of the link: frame encoding, the CRC, every message's payload both ways, and the
 * receiver of §5 with the sequence accounting of §4 and the counters of §5.1. C99, no
 * allocation (the decoder is one struct the caller owns), no library calls but memmove, no
 * assumption that a char has 8 bits: every octet of the wire is held in one `sp_octet`, which
 * is a uint16_t on a target whose char is wider than 8 bits (TI C28x: CHAR_BIT 16) or when
 * SP_OCTET_UINT16 is defined (the host test build uses it, so the tests run the
 * representation the board runs), and an unsigned char otherwise. Only the low 8 bits of an
 * sp_octet are meaningful; the encoder writes values 0..255 and the decoder masks with 0xFF.
 *
 * Adding a message type: a struct for its fields, a member of sp_message's union, a decode
 * and an encode function in stabplat_protocol.c, and one row of its table `sp_messages`.
 */
#ifndef STABPLAT_PROTOCOL_H
#define STABPLAT_PROTOCOL_H

#include <limits.h>
#include <stddef.h>
#include <stdint.h>

#if CHAR_BIT != 8 || defined(SP_OCTET_UINT16)
typedef uint16_t sp_octet;
#else
typedef unsigned char sp_octet;
#endif

#define SP_PROTOCOL_VERSION 1u
#define SP_PROTOCOL_REVISION 2u
#define SP_HEADER_SIZE 8u
#define SP_CRC_SIZE 2u
#define SP_MAX_PAYLOAD 1024u
#define SP_BOARD_MAX_PAYLOAD 32u /* §5: the board MUST limit host frames to this */
#define SP_MAX_FRAME (SP_HEADER_SIZE + SP_MAX_PAYLOAD + SP_CRC_SIZE)
#define SP_MAX_BATCH 39u
#define SP_SAMPLE_SIZE 26u
#define SP_BATCH_HEADER_SIZE 8u
#define SP_WINDOW 32u /* §4: the reorder window */

enum sp_type {
    SP_TELEMETRY = 0x01, SP_STATUS = 0x02, SP_ACK = 0x03, SP_PARAM_REPORT = 0x04,
    SP_SETPOINT = 0x81, SP_SET_PARAM = 0x82, SP_GET_PARAM = 0x83, SP_HEARTBEAT = 0x84,
    SP_DRIFT_CORRECTION = 0x85, SP_MODE_COMMAND = 0x86, SP_ATTITUDE_REFERENCE = 0x87,
    SP_GYRO_CALIBRATION = 0x88
};

enum sp_nack_reason {
    SP_OK = 0, SP_UNKNOWN_TYPE = 1, SP_BAD_LENGTH = 2, SP_BAD_VALUE = 3, SP_OUT_OF_RANGE = 4,
    SP_NOT_ARMED = 5, SP_ESTOP_LATCHED = 6, SP_BAD_MODE = 7, SP_UNKNOWN_PARAM = 8,
    SP_READ_ONLY = 9, SP_BUSY = 10, SP_FAULT_ACTIVE = 11, SP_BAD_VERSION = 12
};

/* Which end a decoder sits at (§6: a type travelling the other way is an unknown type). */
enum sp_receiver { SP_RECEIVER_ANY = 0, SP_RECEIVER_HOST = 1, SP_RECEIVER_BOARD = 2 };

/* --- messages: the fields of the tables, as the integers on the wire ------------------------ */

typedef struct {
    uint16_t adc[9]; /* c0..c8: gyro x y z, acc xp xn yp yn zp zn; 12 bits each */
    uint16_t s;      /* per-sample status bits 0..3 */
    uint16_t encoder[3];
    int16_t motor[3];
} sp_sample;

typedef struct {
    uint32_t t0;
    uint16_t period;
    uint16_t batch_status; /* bits 4..11 (0..3 and 12..15 are sent 0 and ignored) */
    uint16_t n;            /* samples, 1..39 */
    sp_sample samples[SP_MAX_BATCH];
} sp_telemetry;

typedef struct {
    uint32_t ticks, faults, loop_overruns;
    uint16_t supply_mv;
    int16_t temperature;
    uint16_t sample_rate_hz, heartbeat_age_ms;
    uint16_t mode, flags, batch_size, fw_major, fw_minor, fw_patch; /* u8 on the wire */
    uint32_t uptime_ms;
    uint16_t protocol_revision; /* u8 */
} sp_status;

typedef struct { uint16_t command_seq, command_type, result, reason; } sp_ack;
typedef struct { uint16_t param; uint32_t value_bits; } sp_param_value; /* f32 as its bits */
typedef struct { uint16_t mode, lock, ttl_ms; int32_t target[3]; } sp_setpoint;
typedef struct { uint16_t param; } sp_get_param;
typedef struct { uint32_t counter; } sp_heartbeat;
typedef struct { int32_t drift[3]; } sp_drift_correction;
typedef struct { uint16_t action; } sp_mode_command;
/* q: w x y z in units of 2^-30; flags: bit 0 TILT_ONLY (bits 1..7 must be 0, §8.7) */
typedef struct { uint32_t ticks; int32_t q[4]; uint16_t flags; } sp_attitude_reference;
/* correction: δM row-major in units of 1e-6 (§8.8) */
typedef struct { int16_t correction[9]; } sp_gyro_calibration;

typedef struct {
    uint16_t type;     /* the frame's type byte */
    uint16_t seq;
    uint16_t rejected; /* a NackReason when the frame had a good CRC but no message; else 0 */
    union {
        sp_telemetry telemetry;
        sp_status status;
        sp_ack ack;
        sp_param_value param_report, set_param;
        sp_setpoint setpoint;
        sp_get_param get_param;
        sp_heartbeat heartbeat;
        sp_drift_correction drift_correction;
        sp_mode_command mode_command;
        sp_attitude_reference attitude_reference;
        sp_gyro_calibration gyro_calibration;
    } u;
} sp_message;

/* --- encoding ---------------------------------------------------------------------------------- */

uint16_t sp_crc16(const sp_octet *data, size_t n);

/* The payload of `m` (type m->type) into `payload`; returns its length, or 0 when a field is
 * outside what the wire or §5's rules allow (a value that would be an undefined value). */
size_t sp_encode_payload(const sp_message *m, sp_octet *payload);

/* A whole frame with sequence number `seq`; returns its length (10 + payload), 0 if not
 * encodable. `out` needs SP_MAX_FRAME octets. */
size_t sp_encode_frame(const sp_message *m, uint16_t seq, sp_octet *out);

/* --- decoding (§5) ------------------------------------------------------------------------------ */

typedef struct {
    uint32_t bytes_received, frames_ok, crc_errors, bytes_skipped, frames_lost, oversize;
    uint32_t unknown_type, bad_payload, bad_version;
    uint32_t frames_duplicate, frames_reordered, seq_resyncs, sender_restarts;
} sp_counters;

typedef void (*sp_on_message)(void *context, const sp_message *message);

#define SP_FEED_CHUNK 64u

typedef struct {
    sp_octet buf[SP_MAX_FRAME + SP_FEED_CHUNK];
    size_t len;       /* octets in buf */
    size_t floor;     /* buf[0 .. floor) belongs to an accepted frame (the kept 0xA5) */
    uint16_t max_payload;
    uint16_t receiver;
    uint16_t report_rejected;
    uint16_t has_history;
    uint16_t next_seq;
    uint32_t window;  /* bit k: seq next-1-k arrived or is accounted for */
    uint16_t has_uptime;
    uint32_t last_uptime;
    sp_counters counters;
    sp_on_message on_message;
    void *context;
    sp_message scratch; /* the message being delivered */
} sp_decoder;

void sp_decoder_init(sp_decoder *d, uint16_t max_payload, enum sp_receiver receiver,
                     int report_rejected, sp_on_message on_message, void *context);
/* Feed received octets; on_message is called for every message they complete, in order. */
void sp_decoder_feed(sp_decoder *d, const sp_octet *data, size_t n);
/* End of input: give up on the head of the buffer, rescan the rest, close the window. */
void sp_decoder_flush(sp_decoder *d);
/* The link was reopened: drop the buffer and the sequence history (not the uptime). */
void sp_decoder_reset(sp_decoder *d);

#endif
