// MicroPython user C module `tvmav`: the MAVLink 2 framing of the firmware's link, in C where
// the interpreter would be slow or would allocate: the X.25 CRC, SHA-256 signing and checking,
// the replay table, and the conversions between the wire's numbers and array('d') buffers.
// The message layouts (ids, CRC extras, field offsets) are generated from the dialect XML
// (tvude_mav.py, codegen/mavlink.py); nothing here knows a message.
//
//   st = bytearray(tvmav.STATE_LEN); tvmav.set_key(st, key32, link_id, timestamp_bytes6)
//   r = tvmav.take(st, buf, off, avail, pay, table)   # one frame in: (size << 8) | kind/verdict
//   n = tvmav.frame(buf, off, seq, st, layout, *values)  # one message out, packed and signed
//   n = tvmav.finish(buf, off, plen, msgid, crc_extra, seq, sysid, compid, st)  # payload given
//
// Nothing here allocates: every function works on buffers given to it. The receive path and
// the telemetry are one call each, because a call from bytecode costs ~600 M7 instructions:
// more than the CRC of a whole frame.
#include <string.h>
#include <math.h>

#include "py/obj.h"
#include "py/runtime.h"
#include "py/stream.h"

// the firmware is built -Os; this module is the link's hot path (a frame's CRC and hash, the
// telemetry's conversions), -O2 here: fewer instructions for ~4 KiB more code
#pragma GCC optimize("O2")

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define WIRE_IS_NATIVE 1   // MAVLink is little-endian: numbers are copied as they are
#else
#define WIRE_IS_NATIVE 0
#endif

#define HEADER_LEN 10
#define SIG_LEN 13
#define IFLAG_SIGNED 0x01
#define STREAMS 8
// the signing state: key[32], link_id, has_key, timestamp u48 LE, then STREAMS entries of
// (used, sysid, compid, link_id, timestamp u48 LE)
#define ST_KEY 0
#define ST_LINK 32
#define ST_HAS_KEY 33
#define ST_TS 34
#define ST_STREAMS 40
#define STREAM_LEN 10
#define STATE_LEN (ST_STREAMS + STREAMS * STREAM_LEN)
// a signed frame's timestamp at or above this is refused: this end's own follows the accepted
// ones, one up per frame it signs, and would wrap past 2^48 (2^40 units: years of frames)
#define TS_MAX ((UINT64_C(1) << 48) - (UINT64_C(1) << 40))

enum { OK_SIGNED = 0, OK_UNSIGNED = 1, BAD_CRC = 2, BAD_SIGNATURE = 3, REPLAY = 4, NO_KEY = 5,
       NOT_FRAME = 6, UNSIGNED = 7, MISMATCH = 8 };
#define READ_LEN 9     // an entry of take's table
#define PRODUCT 0x80   // a layout record's count flag: the field is the product of two values

// --- X.25 CRC (MAVLink's crc_accumulate), a table a byte --------------------------------------
// CRC_TABLE[t] = (t' << 8) ^ (t' << 3) ^ (t' >> 4), t' = (t ^ (t << 4)) & 0xff: crc_accumulate
// is then crc = (crc >> 8) ^ CRC_TABLE[(crc ^ byte) & 0xff] (5 instructions a byte instead of 15)
static const uint16_t CRC_TABLE[256] = {
    0x0000, 0x1189, 0x2312, 0x329b, 0x4624, 0x57ad, 0x6536, 0x74bf, 0x8c48, 0x9dc1,
    0xaf5a, 0xbed3, 0xca6c, 0xdbe5, 0xe97e, 0xf8f7, 0x1081, 0x0108, 0x3393, 0x221a,
    0x56a5, 0x472c, 0x75b7, 0x643e, 0x9cc9, 0x8d40, 0xbfdb, 0xae52, 0xdaed, 0xcb64,
    0xf9ff, 0xe876, 0x2102, 0x308b, 0x0210, 0x1399, 0x6726, 0x76af, 0x4434, 0x55bd,
    0xad4a, 0xbcc3, 0x8e58, 0x9fd1, 0xeb6e, 0xfae7, 0xc87c, 0xd9f5, 0x3183, 0x200a,
    0x1291, 0x0318, 0x77a7, 0x662e, 0x54b5, 0x453c, 0xbdcb, 0xac42, 0x9ed9, 0x8f50,
    0xfbef, 0xea66, 0xd8fd, 0xc974, 0x4204, 0x538d, 0x6116, 0x709f, 0x0420, 0x15a9,
    0x2732, 0x36bb, 0xce4c, 0xdfc5, 0xed5e, 0xfcd7, 0x8868, 0x99e1, 0xab7a, 0xbaf3,
    0x5285, 0x430c, 0x7197, 0x601e, 0x14a1, 0x0528, 0x37b3, 0x263a, 0xdecd, 0xcf44,
    0xfddf, 0xec56, 0x98e9, 0x8960, 0xbbfb, 0xaa72, 0x6306, 0x728f, 0x4014, 0x519d,
    0x2522, 0x34ab, 0x0630, 0x17b9, 0xef4e, 0xfec7, 0xcc5c, 0xddd5, 0xa96a, 0xb8e3,
    0x8a78, 0x9bf1, 0x7387, 0x620e, 0x5095, 0x411c, 0x35a3, 0x242a, 0x16b1, 0x0738,
    0xffcf, 0xee46, 0xdcdd, 0xcd54, 0xb9eb, 0xa862, 0x9af9, 0x8b70, 0x8408, 0x9581,
    0xa71a, 0xb693, 0xc22c, 0xd3a5, 0xe13e, 0xf0b7, 0x0840, 0x19c9, 0x2b52, 0x3adb,
    0x4e64, 0x5fed, 0x6d76, 0x7cff, 0x9489, 0x8500, 0xb79b, 0xa612, 0xd2ad, 0xc324,
    0xf1bf, 0xe036, 0x18c1, 0x0948, 0x3bd3, 0x2a5a, 0x5ee5, 0x4f6c, 0x7df7, 0x6c7e,
    0xa50a, 0xb483, 0x8618, 0x9791, 0xe32e, 0xf2a7, 0xc03c, 0xd1b5, 0x2942, 0x38cb,
    0x0a50, 0x1bd9, 0x6f66, 0x7eef, 0x4c74, 0x5dfd, 0xb58b, 0xa402, 0x9699, 0x8710,
    0xf3af, 0xe226, 0xd0bd, 0xc134, 0x39c3, 0x284a, 0x1ad1, 0x0b58, 0x7fe7, 0x6e6e,
    0x5cf5, 0x4d7c, 0xc60c, 0xd785, 0xe51e, 0xf497, 0x8028, 0x91a1, 0xa33a, 0xb2b3,
    0x4a44, 0x5bcd, 0x6956, 0x78df, 0x0c60, 0x1de9, 0x2f72, 0x3efb, 0xd68d, 0xc704,
    0xf59f, 0xe416, 0x90a9, 0x8120, 0xb3bb, 0xa232, 0x5ac5, 0x4b4c, 0x79d7, 0x685e,
    0x1ce1, 0x0d68, 0x3ff3, 0x2e7a, 0xe70e, 0xf687, 0xc41c, 0xd595, 0xa12a, 0xb0a3,
    0x8238, 0x93b1, 0x6b46, 0x7acf, 0x4854, 0x59dd, 0x2d62, 0x3ceb, 0x0e70, 0x1ff9,
    0xf78f, 0xe606, 0xd49d, 0xc514, 0xb1ab, 0xa022, 0x92b9, 0x8330, 0x7bc7, 0x6a4e,
    0x58d5, 0x495c, 0x3de3, 0x2c6a, 0x1ef1, 0x0f78,
};

#define CRC_STEP(crc, byte) (((crc) >> 8) ^ CRC_TABLE[((crc) ^ (byte)) & 0xff])

static uint32_t crc_bytes(uint32_t crc, const uint8_t *p, size_t n) {
    const uint8_t *end = p + n;
    for (; end - p >= 4; p += 4) {
        crc = CRC_STEP(crc, p[0]);
        crc = CRC_STEP(crc, p[1]);
        crc = CRC_STEP(crc, p[2]);
        crc = CRC_STEP(crc, p[3]);
    }
    for (; p < end; ++p) {
        crc = CRC_STEP(crc, *p);
    }
    return crc;
}

static uint16_t frame_crc(const uint8_t *f, size_t plen, uint8_t extra) {
    return CRC_STEP(crc_bytes(0xffff, f + 1, HEADER_LEN - 1 + plen), extra);
}

// --- SHA-256 (FIPS 180-4), just enough for the signature --------------------------------------
static const uint32_t K256[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))
#define BSIG0(a) (ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22))
#define BSIG1(e) (ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25))
#define SSIG0(x) (ROR(x, 7) ^ ROR(x, 18) ^ ((x) >> 3))
#define SSIG1(x) (ROR(x, 17) ^ ROR(x, 19) ^ ((x) >> 10))
#define CH(e, f, g) ((g) ^ ((e) & ((f) ^ (g))))
#define MAJ(a, b, c) (((a) & (b)) | ((c) & ((a) | (b))))
// one round with the eight working variables named in place (no shuffling between rounds)
#define ROUND(a, b, c, d, e, f, g, h, i) do { \
        uint32_t t1 = h + BSIG1(e) + CH(e, f, g) + K256[i] + w[i]; \
        d += t1; \
        h = t1 + BSIG0(a) + MAJ(a, b, c); \
    } while (0)
#define ROUND8(i) \
    ROUND(a, b, c, d, e, f, g, h, i);     ROUND(h, a, b, c, d, e, f, g, i + 1); \
    ROUND(g, h, a, b, c, d, e, f, i + 2); ROUND(f, g, h, a, b, c, d, e, i + 3); \
    ROUND(e, f, g, h, a, b, c, d, i + 4); ROUND(d, e, f, g, h, a, b, c, i + 5); \
    ROUND(c, d, e, f, g, h, a, b, i + 6); ROUND(b, c, d, e, f, g, h, a, i + 7)
#define SCHED(i) w[i] = w[(i) - 16] + SSIG0(w[(i) - 15]) + w[(i) - 7] + SSIG1(w[(i) - 2])
#define SCHED8(i) SCHED(i); SCHED((i) + 1); SCHED((i) + 2); SCHED((i) + 3); \
    SCHED((i) + 4); SCHED((i) + 5); SCHED((i) + 6); SCHED((i) + 7)

static uint32_t load_be32(const uint8_t *p) {
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
}

// the hash of every signed frame is the link's hot spot (5 blocks a setpoint): the rounds
// unrolled (GCC then keeps the working variables in registers: ~2 350 M7 instructions a block
// instead of ~3 400 as a loop)
static void sha256_block(uint32_t *hs, const uint8_t *p) {
    uint32_t w[64];
    for (int i = 0; i < 16; ++i) {
        w[i] = load_be32(p + 4 * i);
    }
    SCHED8(16); SCHED8(24); SCHED8(32); SCHED8(40); SCHED8(48); SCHED8(56);
    uint32_t a = hs[0], b = hs[1], c = hs[2], d = hs[3], e = hs[4], f = hs[5], g = hs[6],
        h = hs[7];
    ROUND8(0); ROUND8(8); ROUND8(16); ROUND8(24); ROUND8(32); ROUND8(40); ROUND8(48); ROUND8(56);
    hs[0] += a; hs[1] += b; hs[2] += c; hs[3] += d;
    hs[4] += e; hs[5] += f; hs[6] += g; hs[7] += h;
}

// signature = sha256(key + frame up to and including link_id and timestamp)[:6]; the frame's
// whole blocks are hashed where they are (only the first, behind the key, and the padded last
// one are copied)
static void signature(const uint8_t *key, const uint8_t *frame, size_t len, uint8_t *out) {
    uint32_t hs[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c,
                      0x1f83d9ab, 0x5be0cd19};
    uint8_t block[64];
    uint64_t bits = (uint64_t)(32 + len) * 8;
    size_t fill;
    memcpy(block, key, 32);
    if (len < 32) {
        memcpy(block + 32, frame, len);
        fill = 32 + len;
    } else {
        memcpy(block + 32, frame, 32);
        sha256_block(hs, block);
        frame += 32;
        len -= 32;
        for (; len >= 64; frame += 64, len -= 64) {
            sha256_block(hs, frame);
        }
        memcpy(block, frame, len);
        fill = len;
    }
    // the padding: 0x80, zeros to 56 bytes (into a second block if the first has no room for
    // the length), the length in bits, big-endian
    block[fill++] = 0x80;
    if (fill > 56) {
        memset(block + fill, 0, 64 - fill);
        sha256_block(hs, block);
        fill = 0;
    }
    memset(block + fill, 0, 56 - fill);
    for (int i = 0; i < 8; ++i) {
        block[56 + i] = (uint8_t)(bits >> (56 - 8 * i));
    }
    sha256_block(hs, block);
    for (int i = 0; i < 6; ++i) {
        out[i] = (uint8_t)(hs[i / 4] >> (24 - 8 * (i % 4)));
    }
}

static uint64_t get48(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 5; i >= 0; --i) {
        v = (v << 8) | p[i];
    }
    return v;
}

static void put48(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 6; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

// --- buffers ---------------------------------------------------------------------------------
static uint8_t *bytes_of(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    *len = info.len;
    return (uint8_t *)info.buf;
}

static double *doubles_of(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    if (info.typecode != 'd') {
        mp_raise_TypeError(MP_ERROR_TEXT("array('d') expected"));
    }
    *len = info.len / sizeof(double);
    return (double *)info.buf;
}

static void need(size_t have, size_t want) {
    if (want > have) {
        mp_raise_ValueError(MP_ERROR_TEXT("out of the buffer"));
    }
}

// the (buffer, offset) argument pairs of putf, copy and zero: the buffer's bytes from the
// offset on (an int, within the buffer), and in *left how many there are
static uint8_t *bytes_from(mp_obj_t obj, mp_obj_t off_in, size_t *left, mp_uint_t flags) {
    size_t len;
    uint8_t *b = bytes_of(obj, &len, flags);
    size_t off = mp_obj_get_int(off_in);
    need(len, off);
    *left = len - off;
    return b + off;
}

static size_t wire_size(int code) {
    switch (code) {
        case 'B': case 'b': return 1;
        case 'H': case 'h': return 2;
        case 'I': case 'i': case 'f': return 4;
        case 'Q': case 'q': case 'd': return 8;
    }
    mp_raise_ValueError(MP_ERROR_TEXT("type code"));
}

static void put_le(uint8_t *p, uint64_t v, size_t size) {
    for (size_t i = 0; i < size; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static uint64_t get_le(const uint8_t *p, size_t size) {
    uint64_t v = 0;
    for (size_t i = size; i-- > 0;) {
        v = (v << 8) | p[i];
    }
    return v;
}

static void put_value(uint8_t *p, double x, int code) {
    if (code == 'f') {
        float f = (float)x;
        uint32_t u;
        memcpy(&u, &f, 4);
        if (WIRE_IS_NATIVE) {
            memcpy(p, &u, 4);
        } else {
            put_le(p, u, 4);
        }
        return;
    }
    size_t size = wire_size(code);
    if (code == 'd') {
        uint64_t u;
        memcpy(&u, &x, 8);
        put_le(p, u, 8);
    } else if (code == 'b' || code == 'h' || code == 'i' || code == 'q') {
        put_le(p, (uint64_t)(int64_t)x, size);
    } else {
        put_le(p, x > 0 ? (uint64_t)x : 0, size);
    }
}

static double get_value(const uint8_t *p, int code) {
    if (code == 'd' && WIRE_IS_NATIVE) {
        double d;
        memcpy(&d, p, 8);
        return d;
    }
    size_t size = wire_size(code);
    uint64_t u = get_le(p, size);
    if (code == 'f') {
        uint32_t u32 = (uint32_t)u;
        float f;
        memcpy(&f, &u32, 4);
        return f;
    }
    if (code == 'd') {
        double d;
        memcpy(&d, &u, 8);
        return d;
    }
    if (code == 'b' || code == 'h' || code == 'i') {
        uint64_t sign = (uint64_t)1 << (8 * size - 1);
        return (double)(int64_t)((u ^ sign) - sign);
    }
    return (double)u;
}

// putf(buf, off, src, start, count, code): src[start:start+count] (array('d')) onto the wire
static mp_obj_t tvmav_putf(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t bleft, slen;
    uint8_t *b = bytes_from(args[0], args[1], &bleft, MP_BUFFER_WRITE);
    const double *s = doubles_of(args[2], &slen, MP_BUFFER_READ);
    size_t start = mp_obj_get_int(args[3]), count = mp_obj_get_int(args[4]);
    int code = mp_obj_get_int(args[5]);
    size_t size = wire_size(code);
    need(slen, start + count);
    need(bleft, count * size);
    for (size_t i = 0; i < count; ++i) {
        put_value(b + i * size, s[start + i], code);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_putf_obj, 6, 6, tvmav_putf);

// getf(buf, off, dst, start, count, code[, stride, times]) -> how many were not finite: wire
// values into dst[start:start+count]; with `times`, that many groups of `count`, `stride` bytes
// apart on the wire, one after the other in dst (a setpoint's q, qd, qdd in one call)
static mp_obj_t tvmav_getf(size_t n_args, const mp_obj_t *args) {
    size_t blen, dlen;
    const uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[1]);
    double *d = doubles_of(args[2], &dlen, MP_BUFFER_WRITE);
    size_t start = mp_obj_get_int(args[3]), count = mp_obj_get_int(args[4]);
    int code = mp_obj_get_int(args[5]);
    size_t size = wire_size(code);
    size_t stride = n_args > 6 ? (size_t)mp_obj_get_int(args[6]) : count * size;
    size_t times = n_args > 7 ? (size_t)mp_obj_get_int(args[7]) : 1;
    need(dlen, start + times * count);
    if (times > 0) {
        need(blen, off + (times - 1) * stride + count * size);
    }
    mp_int_t bad = 0;
    for (size_t t = 0; t < times; ++t) {
        for (size_t i = 0; i < count; ++i) {
            double v = get_value(b + off + t * stride + i * size, code);
            bad += !(v - v == 0);
            d[start + t * count + i] = v;
        }
    }
    return MP_OBJ_NEW_SMALL_INT(bad);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_getf_obj, 6, 8, tvmav_getf);

// put(buf, off, value, code[, mul]): one number (a small int or a float; times `mul`, a small
// int, computed in 64 bits: e.g. a cycle count times its period in us) onto the wire
static mp_obj_t tvmav_put(size_t n_args, const mp_obj_t *args) {
    size_t blen;
    uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    int code = mp_obj_get_int(args[3]);
    int64_t mul = n_args > 4 ? mp_obj_get_int(args[4]) : 1;
    need(blen, off + wire_size(code));
    if (mp_obj_is_small_int(args[2]) && code != 'f' && code != 'd') {
        int64_t v = (int64_t)MP_OBJ_SMALL_INT_VALUE(args[2]) * mul;
        put_le(b + off, (uint64_t)v, wire_size(code));
    } else {
        put_value(b + off, mp_obj_get_float(args[2]) * (double)mul, code);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_put_obj, 4, 5, tvmav_put);

// copy(dst, doff, src, soff, count): bytes from src[soff:] to dst[doff:] (no slice objects)
static mp_obj_t tvmav_copy(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t dleft, sleft;
    uint8_t *d = bytes_from(args[0], args[1], &dleft, MP_BUFFER_WRITE);
    const uint8_t *s = bytes_from(args[2], args[3], &sleft, MP_BUFFER_READ);
    size_t count = mp_obj_get_int(args[4]);
    need(dleft, count);
    need(sleft, count);
    memmove(d, s, count);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_copy_obj, 5, 5, tvmav_copy);

// get(buf, off, code) -> int: one wire number as a small int (floats rounded, unsigned values
// kept to 30 bits so that they stay small ints on 32-bit ports)
static mp_obj_t tvmav_get(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t code_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in);
    int code = mp_obj_get_int(code_in);
    need(blen, off + wire_size(code));
    double v = get_value(b + off, code);
    if (!(v - v == 0)) {
        return MP_OBJ_NEW_SMALL_INT(-1);
    }
    if (v > 0x3FFFFFFF || v < -0x3FFFFFFF) {
        return MP_OBJ_NEW_SMALL_INT(code == 'f' || code == 'd' ? -1 :
            (mp_int_t)((uint64_t)v & 0x3FFFFFFF));
    }
    return MP_OBJ_NEW_SMALL_INT((mp_int_t)(v < 0 ? v - 0.5 : v + 0.5));
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_get_obj, tvmav_get);

// zero(buf, off, count)
static mp_obj_t tvmav_zero(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t count_in) {
    size_t left;
    uint8_t *b = bytes_from(buf_in, off_in, &left, MP_BUFFER_WRITE);
    size_t count = mp_obj_get_int(count_in);
    need(left, count);
    memset(b, 0, count);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_zero_obj, tvmav_zero);

// find(names, buf, off) -> the index of the 16-byte id at buf[off:off+16] among `names`
// (k ids of 16 bytes, NUL padded), or -1
static mp_obj_t tvmav_find(mp_obj_t names_in, mp_obj_t buf_in, mp_obj_t off_in) {
    size_t nlen, blen;
    const uint8_t *names = bytes_of(names_in, &nlen, MP_BUFFER_READ);
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in);
    need(blen, off + 16);
    for (size_t i = 0; i + 16 <= nlen; i += 16) {
        if (memcmp(names + i, b + off, 16) == 0) {
            return MP_OBJ_NEW_SMALL_INT(i / 16);
        }
    }
    return MP_OBJ_NEW_SMALL_INT(-1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_find_obj, tvmav_find);

// within(x, i, lo, hi) -> bool: x[i] finite and lo[i] <= x[i] <= hi[i]
static mp_obj_t tvmav_within(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t xl, ll, hl;
    const double *x = doubles_of(args[0], &xl, MP_BUFFER_READ);
    size_t i = mp_obj_get_int(args[1]);
    const double *lo = doubles_of(args[2], &ll, MP_BUFFER_READ);
    const double *hi = doubles_of(args[3], &hl, MP_BUFFER_READ);
    need(xl, i + 1);
    need(ll, i + 1);
    need(hl, i + 1);
    return mp_obj_new_bool(x[i] - x[i] == 0 && x[i] >= lo[i] && x[i] <= hi[i]);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_within_obj, 4, 4, tvmav_within);

// outside(x, lo, hi) -> the first j with x[j] outside [lo[j], hi[j]] (or not finite), or -1
static mp_obj_t tvmav_outside(mp_obj_t x_in, mp_obj_t lo_in, mp_obj_t hi_in) {
    size_t xl, ll, hl;
    const double *x = doubles_of(x_in, &xl, MP_BUFFER_READ);
    const double *lo = doubles_of(lo_in, &ll, MP_BUFFER_READ);
    const double *hi = doubles_of(hi_in, &hl, MP_BUFFER_READ);
    need(ll, xl);
    need(hl, xl);
    for (size_t j = 0; j < xl; ++j) {
        if (!(x[j] >= lo[j] && x[j] <= hi[j])) {
            return MP_OBJ_NEW_SMALL_INT(j);
        }
    }
    return MP_OBJ_NEW_SMALL_INT(-1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_outside_obj, tvmav_outside);

// --- the setpoint FIFO ------------------------------------------------------------------------
// fifo: array('i') [head, queued, slots]; ring: array('d') of slots records of `width` doubles
// (width = len(ring) / slots); seqs: array('i') of slots sequence numbers. One push and one pop
// a cycle, in C: in bytecode they were ~20 attribute loads and stores and three calls.
enum { FIFO_OK = 0, FIFO_FULL = 1, FIFO_NONFINITE = 2, FIFO_EMPTY = -1, FIFO_OUTSIDE = -2 };

static int32_t *ints_of(mp_obj_t obj, size_t *len) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, MP_BUFFER_RW);
    if (info.typecode != 'i') {
        mp_raise_TypeError(MP_ERROR_TEXT("array('i') expected"));
    }
    *len = info.len / sizeof(int32_t);
    return (int32_t *)info.buf;
}

// push(fifo, ring, seqs, pay, layout) -> FIFO_OK, FIFO_FULL (dropped) or FIFO_NONFINITE (not
// queued): the message in `pay` into the next free slot. layout (bytes): the offset of the first
// group, its count, wire code, the stride of the groups, how many, then the offset of the
// sequence number (u32, kept to 30 bits as get does) and its code
static int push_one(mp_obj_t fifo_in, mp_obj_t ring_in, mp_obj_t seqs_in, const uint8_t *pay,
    size_t plen, mp_obj_t layout_in) {
    size_t flen, rlen, slen, llen;
    int32_t *fifo = ints_of(fifo_in, &flen);
    double *ring = doubles_of(ring_in, &rlen, MP_BUFFER_WRITE);
    int32_t *seqs = ints_of(seqs_in, &slen);
    const uint8_t *lay = bytes_of(layout_in, &llen, MP_BUFFER_READ);
    need(flen, 3);
    need(llen, 7);
    size_t slots = fifo[2], off = lay[0], count = lay[1], stride = lay[3], times = lay[4];
    int code = lay[2];
    size_t size = wire_size(code);
    if (slots == 0 || slen < slots || fifo[0] < 0 || (size_t)fifo[0] >= slots || fifo[1] < 0) {
        mp_raise_ValueError(MP_ERROR_TEXT("fifo"));
    }
    if (count == 0 || times == 0) {
        mp_raise_ValueError(MP_ERROR_TEXT("layout"));
    }
    size_t width = rlen / slots;
    need(width, count * times);
    need(plen, off + (times - 1) * stride + count * size);
    need(plen, lay[5] + wire_size(lay[6]));
    if ((size_t)fifo[1] >= slots) {
        return FIFO_FULL;
    }
    size_t i = (fifo[0] + fifo[1]) % slots;
    double *d = ring + i * width;
    int bad = 0;
    for (size_t t = 0; t < times; ++t) {
        for (size_t j = 0; j < count; ++j) {
            double v = get_value(pay + off + t * stride + j * size, code);
            bad |= !(v - v == 0);
            d[t * count + j] = v;
        }
    }
    if (bad) {
        return FIFO_NONFINITE;
    }
    seqs[i] = (int32_t)((uint64_t)get_value(pay + lay[5], lay[6]) & 0x3FFFFFFF);
    fifo[1] += 1;
    return FIFO_OK;
}

static mp_obj_t tvmav_push(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t plen;
    const uint8_t *pay = bytes_of(args[3], &plen, MP_BUFFER_READ);
    return MP_OBJ_NEW_SMALL_INT(push_one(args[0], args[1], args[2], pay, plen, args[4]));
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_push_obj, 5, 5, tvmav_push);

// pop(fifo, ring, seqs, dst, lo, hi) -> the sequence number of the oldest slot, copied into dst
// (len(dst) doubles) and taken off; FIFO_EMPTY; or, with bounds (lo, hi: array('d'); None for
// none), FIFO_OUTSIDE when one of its first len(lo) values is outside [lo, hi] (or not
// finite): it is then left queued (the caller holds first, then pops it without bounds).
// pop(ctx, bounded): the same with the six in a tuple made once, ctx = (fifo, ring, seqs, dst,
// lo, hi), the bounds applied if `bounded` is true (the loop's call: two arguments to load
// from bytecode, not six)
static mp_obj_t tvmav_pop(size_t n_args, const mp_obj_t *args) {
    mp_obj_t six[6];
    if (n_args == 2) {
        size_t clen;
        mp_obj_t *ctx;
        mp_obj_get_array(args[0], &clen, &ctx);   // a tuple or list, else TypeError
        if (clen != 6) {
            mp_raise_ValueError(MP_ERROR_TEXT("pop context"));
        }
        memcpy(six, ctx, sizeof six);
        if (!mp_obj_is_true(args[1])) {
            six[4] = mp_const_none;
        }
        args = six;
    } else if (n_args != 6) {
        mp_raise_TypeError(MP_ERROR_TEXT("pop: 2 or 6 arguments"));
    }
    size_t flen, rlen, slen, dlen;
    int32_t *fifo = ints_of(args[0], &flen);
    const double *ring = doubles_of(args[1], &rlen, MP_BUFFER_READ);
    int32_t *seqs = ints_of(args[2], &slen);
    double *dst = doubles_of(args[3], &dlen, MP_BUFFER_WRITE);
    need(flen, 3);
    size_t slots = fifo[2];
    if (slots == 0 || slen < slots || fifo[0] < 0 || (size_t)fifo[0] >= slots) {
        mp_raise_ValueError(MP_ERROR_TEXT("fifo"));
    }
    if (fifo[1] <= 0) {
        return MP_OBJ_NEW_SMALL_INT(FIFO_EMPTY);
    }
    size_t width = rlen / slots, i = fifo[0];
    need(width, dlen);
    const double *src = ring + i * width;
    if (args[4] != mp_const_none) {
        size_t ll, hl;
        const double *lo = doubles_of(args[4], &ll, MP_BUFFER_READ);
        const double *hi = doubles_of(args[5], &hl, MP_BUFFER_READ);
        need(hl, ll);
        need(width, ll);
        for (size_t j = 0; j < ll; ++j) {
            if (!(src[j] >= lo[j] && src[j] <= hi[j])) {
                return MP_OBJ_NEW_SMALL_INT(FIFO_OUTSIDE);
            }
        }
    }
    memcpy(dst, src, dlen * sizeof(double));
    fifo[0] = (i + 1) % slots;
    fifo[1] -= 1;
    return MP_OBJ_NEW_SMALL_INT(seqs[i]);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_pop_obj, 2, 6, tvmav_pop);

// --- signing state ---------------------------------------------------------------------------
static uint8_t *state_of(mp_obj_t st_in) {
    size_t len;
    uint8_t *st = bytes_of(st_in, &len, MP_BUFFER_WRITE);
    need(len, STATE_LEN);
    return st;
}

// set_key(st, key, link_id, timestamp6): the secret key (32 bytes), this end's link id and its
// first signing timestamp (6 bytes LE, 10 us units since 2015-01-01); clears the streams
static mp_obj_t tvmav_set_key(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    uint8_t *st = state_of(args[0]);
    size_t klen, tlen;
    const uint8_t *key = bytes_of(args[1], &klen, MP_BUFFER_READ);
    const uint8_t *ts = bytes_of(args[3], &tlen, MP_BUFFER_READ);
    if (klen != 32 || tlen != 6) {
        mp_raise_ValueError(MP_ERROR_TEXT("key: 32 bytes, timestamp: 6"));
    }
    memset(st, 0, STATE_LEN);
    memcpy(st + ST_KEY, key, 32);
    st[ST_LINK] = mp_obj_get_int(args[2]);
    st[ST_HAS_KEY] = 1;
    memcpy(st + ST_TS, ts, 6);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_set_key_obj, 4, 4, tvmav_set_key);

// the frame at f, its payload (f[10:10+plen]) written: trimmed of trailing zeros as MAVLink 2
// does, the header, the CRC and, with a key in `st`, the signature (the timestamp then
// advances by 1). The caller has checked the room: 10 + plen + 2 + 13 bytes. Its length.
static size_t finish_frame(uint8_t *f, size_t plen, uint32_t msgid, uint8_t extra, uint8_t seq,
                           uint8_t sysid, uint8_t compid, uint8_t *st) {
    int sign = st != NULL && st[ST_HAS_KEY];
    while (plen > 1 && f[HEADER_LEN + plen - 1] == 0) {
        --plen;
    }
    f[0] = 0xFD;
    f[1] = plen;
    f[2] = sign ? IFLAG_SIGNED : 0;
    f[3] = 0;
    f[4] = seq;
    f[5] = sysid;
    f[6] = compid;
    f[7] = msgid & 0xff;
    f[8] = (msgid >> 8) & 0xff;
    f[9] = (msgid >> 16) & 0xff;
    uint16_t crc = frame_crc(f, plen, extra);
    size_t n = HEADER_LEN + plen;
    f[n++] = crc & 0xff;
    f[n++] = crc >> 8;
    if (sign) {
        f[n] = st[ST_LINK];
        memcpy(f + n + 1, st + ST_TS, 6);
        signature(st + ST_KEY, f, n + 7, f + n + 7);
        put48(st + ST_TS, get48(st + ST_TS) + 1);
        n += SIG_LEN;
    }
    return n;
}

// finish(buf, off, plen, msgid, crc_extra, seq, sysid, compid, st) -> frame length: the frame
// at buf[off], its payload (buf[off+10:off+10+plen]) written by the caller (finish_frame)
static mp_obj_t tvmav_finish(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t blen;
    uint8_t *f = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    size_t plen = mp_obj_get_int(args[2]);
    uint8_t *st = args[8] == mp_const_none ? NULL : state_of(args[8]);
    need(255, plen);
    need(blen, off + HEADER_LEN + plen + 2 + (st != NULL && st[ST_HAS_KEY] ? SIG_LEN : 0));
    size_t n = finish_frame(f + off, plen, mp_obj_get_int(args[3]), mp_obj_get_int(args[4]),
                            mp_obj_get_int(args[5]), mp_obj_get_int(args[6]),
                            mp_obj_get_int(args[7]), st);
    return MP_OBJ_NEW_SMALL_INT(n);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_finish_obj, 9, 9, tvmav_finish);

// frame(buf, off, seq, st, layout, *values) -> frame length: one whole message at buf[off],
// its payload packed from `values`, then framed and signed as finish does. `layout`
// (tvude_mav.OUT_<MSG>, generated): msgid u24 LE, crc_extra, payload length, sysid, compid,
// then per field in the message's declared order (pymavlink's argument order) its wire offset,
// type code and count. A scalar field takes a small int or a float (count flag PRODUCT: two
// small ints, multiplied in 64 bits: a cycle count times its period); an array field an
// array('d') (converted to the wire type) or, for bytes, any bytes-like object, of at most
// `count` items (the rest zero).
static mp_obj_t tvmav_frame(size_t n_args, const mp_obj_t *args) {
    size_t blen, llen;
    uint8_t *f = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    uint8_t seq = mp_obj_get_int(args[2]);
    uint8_t *st = args[3] == mp_const_none ? NULL : state_of(args[3]);
    const uint8_t *lay = bytes_of(args[4], &llen, MP_BUFFER_READ);
    if (llen < 7 || (llen - 7) % 3 != 0) {
        mp_raise_ValueError(MP_ERROR_TEXT("layout"));
    }
    size_t plen = lay[4];
    need(blen, off + HEADER_LEN + plen + 2 + SIG_LEN);
    f += off;
    uint8_t *pay = f + HEADER_LEN;
    memset(pay, 0, plen);
    size_t v = 5;   // the next value in args
    for (size_t r = 7; r < llen; r += 3) {
        size_t at = lay[r], count = lay[r + 2] & ~PRODUCT;
        int code = lay[r + 1];
        size_t size = wire_size(code);
        need(plen, at + count * size);
        need(n_args, v + ((lay[r + 2] & PRODUCT) ? 2 : 1));
        mp_obj_t x = args[v++];
        if (lay[r + 2] & PRODUCT) {
            int64_t p = (int64_t)mp_obj_get_int(x) * mp_obj_get_int(args[v++]);
            put_le(pay + at, (uint64_t)p, size);
        } else if (count == 1) {
            if (mp_obj_is_small_int(x) && code != 'f' && code != 'd') {
                put_le(pay + at, (uint64_t)(int64_t)MP_OBJ_SMALL_INT_VALUE(x), size);
            } else {
                put_value(pay + at, mp_obj_get_float(x), code);
            }
        } else {
            mp_buffer_info_t info;
            mp_get_buffer_raise(x, &info, MP_BUFFER_READ);
            if (info.typecode == 'd') {
                size_t k = info.len / sizeof(double);
                const double *src = (const double *)info.buf;
                for (size_t i = 0; i < k && i < count; ++i) {
                    put_value(pay + at + i * size, src[i], code);
                }
            } else if (size == 1) {
                memcpy(pay + at, info.buf, info.len < count ? info.len : count);
            } else {
                mp_raise_TypeError(MP_ERROR_TEXT("array('d') or bytes expected"));
            }
        }
    }
    if (v != n_args) {
        mp_raise_TypeError(MP_ERROR_TEXT("values do not match the layout"));
    }
    uint32_t msgid = lay[0] | ((uint32_t)lay[1] << 8) | ((uint32_t)lay[2] << 16);
    return MP_OBJ_NEW_SMALL_INT(finish_frame(f, plen, msgid, lay[3], seq, lay[5], lay[6], st));
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_frame_obj, 5, 64, tvmav_frame);

// the length of the MAVLink 2 frame at b[off], or 0 when the bytes there are not the start
// of a whole one (avail <= the buffer's length)
static size_t whole_frame(const uint8_t *b, size_t off, size_t avail) {
    if (off + HEADER_LEN > avail || b[off] != 0xFD || (b[off + 2] & ~IFLAG_SIGNED) != 0) {
        return 0;
    }
    size_t n = HEADER_LEN + b[off + 1] + 2 + ((b[off + 2] & IFLAG_SIGNED) ? SIG_LEN : 0);
    return off + n <= avail ? n : 0;
}

// frame_len(buf, off, avail) -> the length of the MAVLink 2 frame at buf[off], or -1 when the
// bytes there are not the start of a whole one
static mp_obj_t tvmav_frame_len(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t avail_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in), avail = mp_obj_get_int(avail_in);
    size_t n = avail <= blen ? whole_frame(b, off, avail) : 0;
    return MP_OBJ_NEW_SMALL_INT(n ? (mp_int_t)n : -1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_frame_len_obj, tvmav_frame_len);

// the verdict on the whole frame at f: OK_SIGNED, OK_UNSIGNED, BAD_CRC, BAD_SIGNATURE, REPLAY or
// NO_KEY. A good signature whose timestamp is newer than the last of its (sysid, compid,
// link_id) stream is OK_SIGNED; the stream's timestamp and this end's own (never behind what it
// has accepted) advance then.
static int verify(uint8_t *st, const uint8_t *f, uint8_t extra) {
    size_t plen = f[1];
    uint16_t crc = frame_crc(f, plen, extra);
    const uint8_t *c = f + HEADER_LEN + plen;
    if (c[0] != (crc & 0xff) || c[1] != (crc >> 8)) {
        return BAD_CRC;
    }
    if (!(f[2] & IFLAG_SIGNED)) {
        return OK_UNSIGNED;
    }
    if (!st[ST_HAS_KEY]) {
        return NO_KEY;
    }
    const uint8_t *sig = c + 2;   // link_id, timestamp[6], signature[6]
    uint8_t mine[6];
    signature(st + ST_KEY, f, HEADER_LEN + plen + 2 + 7, mine);
    if (memcmp(mine, sig + 7, 6) != 0) {
        return BAD_SIGNATURE;
    }
    uint64_t ts = get48(sig + 1);
    if (ts >= TS_MAX) {
        return BAD_SIGNATURE;
    }
    uint8_t *slot = NULL, *oldest = NULL;
    for (int i = 0; i < STREAMS; ++i) {
        uint8_t *e = st + ST_STREAMS + i * STREAM_LEN;
        if (e[0] && e[1] == f[5] && e[2] == f[6] && e[3] == sig[0]) {
            slot = e;
            break;
        }
        if (oldest == NULL || !e[0] || (oldest[0] && get48(e + 4) < get48(oldest + 4))) {
            oldest = e;
        }
    }
    if (slot != NULL && ts <= get48(slot + 4)) {
        return REPLAY;
    }
    if (slot == NULL) {   // a new stream (or the table full: the stalest one is forgotten)
        slot = oldest;
        slot[0] = 1;
        slot[1] = f[5];
        slot[2] = f[6];
        slot[3] = sig[0];
    }
    put48(slot + 4, ts);
    if (ts > get48(st + ST_TS)) {
        put48(st + ST_TS, ts);
    }
    return OK_SIGNED;
}

// accept(st, buf, off, crc_extra) -> the verdict (verify) on the whole frame at buf[off]
// (frame_len said so)
static mp_obj_t tvmav_accept(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    uint8_t *st = state_of(args[0]);
    size_t blen;
    const uint8_t *f = bytes_of(args[1], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[2]);
    uint8_t extra = mp_obj_get_int(args[3]);
    need(blen, off + HEADER_LEN);
    need(blen, off + HEADER_LEN + f[off + 1] + 2 + ((f[off + 2] & IFLAG_SIGNED) ? SIG_LEN : 0));
    return MP_OBJ_NEW_SMALL_INT(verify(st, f + off, extra));
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_accept_obj, 4, 4, tvmav_accept);

// take(st, buf, off, avail, pay, table) -> (size << 8) | code: the frame at buf[off] read in
// one call. `table`: the kind for a frame that is not for this end, this end's system id,
// then per message read 9 bytes: msgid u24 LE, crc_extra, kind (1..15), signed only (0/1),
// the offset of its target_system (0xFF: none), the offset of a byte that must hold the next
// value (0xFF: none; a setpoint's joint count). Code: the message's kind, when the frame is
// whole, of a known message, its CRC good, signed (with a good signature, not replayed) if it
// must be, for this end (target 0 or ours) and its check byte right: its payload then in
// `pay`, zero-extended to pay's length (MAVLink 2 trims trailing zeros); the not-for-us kind
// for an unknown message (not checked) or another target; else (verdict << 4), the verdict
// BAD_CRC, BAD_SIGNATURE, NO_KEY, REPLAY, UNSIGNED (a signed-only message without a
// signature), MISMATCH (the check byte) or NOT_FRAME (no whole MAVLink 2 frame here: size is
// then the rest, avail - off).
static int take_frame(uint8_t *st, const uint8_t *b, size_t blen, size_t off, size_t avail,
    uint8_t *pay, size_t plen_max, const uint8_t *tab, size_t tlen) {
    need(tlen, 2);
    size_t size = avail <= blen ? whole_frame(b, off, avail) : 0;
    if (size == 0) {
        size = avail > off ? avail - off : 0;
        return (int)((size << 8) | (NOT_FRAME << 4));
    }
    const uint8_t *f = b + off;
    uint32_t msgid = f[7] | ((uint32_t)f[8] << 8) | ((uint32_t)f[9] << 16);
    const uint8_t *m = NULL;
    for (size_t r = 2; r + READ_LEN <= tlen; r += READ_LEN) {
        if ((tab[r] | ((uint32_t)tab[r + 1] << 8) | ((uint32_t)tab[r + 2] << 16)) == msgid) {
            m = tab + r;
            break;
        }
    }
    if (m == NULL) {
        return (int)((size << 8) | tab[0]);
    }
    int verdict = verify(st, f, m[3]);
    if (verdict != OK_SIGNED && verdict != OK_UNSIGNED) {
        return (int)((size << 8) | (verdict << 4));
    }
    size_t plen = f[1] < plen_max ? f[1] : plen_max;
    memcpy(pay, f + HEADER_LEN, plen);
    memset(pay + plen, 0, plen_max - plen);
    if (m[5] && verdict != OK_SIGNED) {
        return (int)((size << 8) | (UNSIGNED << 4));
    }
    if (m[6] != 0xFF && m[6] < plen_max && pay[m[6]] != 0 && pay[m[6]] != tab[1]) {
        return (int)((size << 8) | tab[0]);
    }
    if (m[7] != 0xFF && (m[7] >= plen_max || pay[m[7]] != m[8])) {
        return (int)((size << 8) | (MISMATCH << 4));
    }
    return (int)((size << 8) | (m[4] & 0x0F));
}

static mp_obj_t tvmav_take(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    uint8_t *st = state_of(args[0]);
    size_t blen, plen_max, tlen;
    const uint8_t *b = bytes_of(args[1], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[2]), avail = mp_obj_get_int(args[3]);
    uint8_t *pay = bytes_of(args[4], &plen_max, MP_BUFFER_WRITE);
    const uint8_t *tab = bytes_of(args[5], &tlen, MP_BUFFER_READ);
    return MP_OBJ_NEW_SMALL_INT(take_frame(st, b, blen, off, avail, pay, plen_max, tab, tlen));
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_take_obj, 6, 6, tvmav_take);

// --- the link drain --------------------------------------------------------------------------
// drain(src, ctx) -> kind: the host link read until a frame needs the application, in one call
// (from bytecode it was two link.next and two link_recv calls a cycle, take and push: ~17 000
// M7 instructions beside the hash). Datagrams come from `src`: a socket (read once, as
// tvude.recv_once; an empty datagram skipped) or a callable, src(rx) -> its length (0 or
// None: nothing waiting). Each frame is take()n; a setpoint is push()ed into the FIFO and the
// drain goes on, as it does past a frame of no use here (OTHER, an unsigned HEARTBEAT: a ground
// station's must not feed the host watchdog); any other message returns its kind (its payload
// in pay, its sender in ls), a refused frame BAD (counted), a setpoint that did not fit BAD
// (counted), one with a NaN or an infinity NONFINITE, and NONE when nothing more is waiting.
// ctx: (st, rx, ls, pay, reads, fifo, ring, seqs, layout, kinds): take's and push's buffers;
// rx one byte longer than a datagram may be (a longer one is dropped, BAD); ls array('i'):
// the datagram's length and its next frame's offset, the refusals (unsigned, signature, replay,
// bad) and the last sender (sysid, compid); kinds (bytes): the application's NONE, SETPOINT,
// HEARTBEAT, BAD, OTHER and NONFINITE.
enum { LS_RX_N, LS_RX_AT, LS_UNSIGNED, LS_SIGNATURE, LS_REPLAY, LS_BAD, LS_SYSID, LS_COMPID,
       LS_LEN };
enum { K_NONE, K_SETPOINT, K_HEARTBEAT, K_BAD, K_OTHER, K_NONFINITE, K_LEN };
#define DRAIN_CTX 10

static mp_int_t recv_datagram(mp_obj_t src, mp_obj_t rx, uint8_t *buf, size_t len) {
    if (mp_obj_is_callable(src)) {
        mp_obj_t got = mp_call_function_1(src, rx);
        return got == mp_const_none ? 0 : mp_obj_get_int(got);
    }
    for (;;) {
        int err;
        mp_uint_t got = mp_stream_rw(src, buf, len, &err, MP_STREAM_RW_READ | MP_STREAM_RW_ONCE);
        if (err != 0) {
            if (mp_is_nonblocking_error(err)) {
                return 0;
            }
            mp_raise_OSError(err);
        }
        if (got != 0) {
            return (mp_int_t)got;
        }
    }
}

static mp_obj_t tvmav_drain(mp_obj_t src, mp_obj_t ctx_in) {
    size_t n;
    mp_obj_t *ctx;
    mp_obj_get_array(ctx_in, &n, &ctx);
    if (n != DRAIN_CTX) {
        mp_raise_ValueError(MP_ERROR_TEXT("drain: ctx of 10"));
    }
    uint8_t *st = state_of(ctx[0]);
    size_t blen, llen, plen_max, tlen, klen;
    uint8_t *rx = bytes_of(ctx[1], &blen, MP_BUFFER_WRITE);
    int32_t *ls = ints_of(ctx[2], &llen);
    uint8_t *pay = bytes_of(ctx[3], &plen_max, MP_BUFFER_WRITE);
    const uint8_t *tab = bytes_of(ctx[4], &tlen, MP_BUFFER_READ);
    const uint8_t *kinds = bytes_of(ctx[9], &klen, MP_BUFFER_READ);
    need(llen, LS_LEN);
    need(klen, K_LEN);
    need(blen, 2);
    for (;;) {
        int32_t at = ls[LS_RX_AT];
        if (at < 0 || at >= ls[LS_RX_N]) {
            mp_int_t got = recv_datagram(src, ctx[1], rx, blen);
            ls[LS_RX_N] = 0;
            ls[LS_RX_AT] = at = 0;
            if (got <= 0) {
                return MP_OBJ_NEW_SMALL_INT(kinds[K_NONE]);
            }
            if ((size_t)got > blen - 1) {   // longer than the buffer: not read, dropped
                ls[LS_BAD] += 1;
                return MP_OBJ_NEW_SMALL_INT(kinds[K_BAD]);
            }
            ls[LS_RX_N] = (int32_t)got;
        }
        int r = take_frame(st, rx, blen, at, ls[LS_RX_N], pay, plen_max, tab, tlen);
        ls[LS_RX_AT] = at + (r >> 8);
        int kind = r & 0xFF;
        if (kind == kinds[K_SETPOINT]) {
            int p = push_one(ctx[5], ctx[6], ctx[7], pay, plen_max, ctx[8]);
            if (p == FIFO_FULL) {       // the host is too far ahead: this one is dropped
                ls[LS_BAD] += 1;
                return MP_OBJ_NEW_SMALL_INT(kinds[K_BAD]);
            }
            if (p == FIFO_NONFINITE) {
                return MP_OBJ_NEW_SMALL_INT(kinds[K_NONFINITE]);
            }
            continue;
        }
        if (kind < 16) {
            if (kind == kinds[K_OTHER]
                || (kind == kinds[K_HEARTBEAT] && !(rx[at + 2] & IFLAG_SIGNED))) {
                continue;
            }
            ls[LS_SYSID] = rx[at + 5];
            ls[LS_COMPID] = rx[at + 6];
            return MP_OBJ_NEW_SMALL_INT(kind);
        }
        int verdict = kind >> 4;       // refused: counted
        if (verdict == REPLAY) {
            ls[LS_REPLAY] += 1;
        } else if (verdict == UNSIGNED) {
            ls[LS_UNSIGNED] += 1;
        } else if (verdict == BAD_SIGNATURE || verdict == NO_KEY) {
            ls[LS_SIGNATURE] += 1;
        } else {                        // BAD_CRC, MISMATCH or NOT_FRAME
            ls[LS_BAD] += 1;
        }
        return MP_OBJ_NEW_SMALL_INT(kinds[K_BAD]);
    }
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvmav_drain_obj, tvmav_drain);

// seek(buf, off, avail, msgid) -> the offset of the first whole frame of message `msgid` at or
// after buf[off] (the frames of one datagram, back to back), or -1
static mp_obj_t tvmav_seek(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t blen;
    const uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[1]), avail = mp_obj_get_int(args[2]);
    uint32_t msgid = mp_obj_get_int(args[3]);
    if (avail > blen) {
        return MP_OBJ_NEW_SMALL_INT(-1);
    }
    size_t n;
    while ((n = whole_frame(b, off, avail)) != 0) {
        if ((b[off + 7] | ((uint32_t)b[off + 8] << 8) | ((uint32_t)b[off + 9] << 16)) == msgid) {
            return MP_OBJ_NEW_SMALL_INT(off);
        }
        off += n;
    }
    return MP_OBJ_NEW_SMALL_INT(-1);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_seek_obj, 4, 4, tvmav_seek);

// send_n(sock, buf, n): buf[0:n] as one datagram (a memoryview slice would allocate)
static mp_obj_t tvmav_send_n(mp_obj_t sock_in, mp_obj_t buf_in, mp_obj_t n_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t n = mp_obj_get_int(n_in);
    need(blen, n);
    int err;
    mp_stream_rw(sock_in, (void *)b, n, &err, MP_STREAM_RW_WRITE | MP_STREAM_RW_ONCE);
    if (err != 0 && !mp_is_nonblocking_error(err)) {
        return MP_OBJ_NEW_SMALL_INT(-err);
    }
    return MP_OBJ_NEW_SMALL_INT(err ? 0 : (mp_int_t)n);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_send_n_obj, tvmav_send_n);

static const mp_rom_map_elem_t tvmav_module_globals_table[] = {
    { MP_ROM_QSTR(MP_QSTR___name__), MP_ROM_QSTR(MP_QSTR_tvmav) },
    { MP_ROM_QSTR(MP_QSTR_putf), MP_ROM_PTR(&tvmav_putf_obj) },
    { MP_ROM_QSTR(MP_QSTR_getf), MP_ROM_PTR(&tvmav_getf_obj) },
    { MP_ROM_QSTR(MP_QSTR_put), MP_ROM_PTR(&tvmav_put_obj) },
    { MP_ROM_QSTR(MP_QSTR_get), MP_ROM_PTR(&tvmav_get_obj) },
    { MP_ROM_QSTR(MP_QSTR_zero), MP_ROM_PTR(&tvmav_zero_obj) },
    { MP_ROM_QSTR(MP_QSTR_copy), MP_ROM_PTR(&tvmav_copy_obj) },
    { MP_ROM_QSTR(MP_QSTR_find), MP_ROM_PTR(&tvmav_find_obj) },
    { MP_ROM_QSTR(MP_QSTR_within), MP_ROM_PTR(&tvmav_within_obj) },
    { MP_ROM_QSTR(MP_QSTR_outside), MP_ROM_PTR(&tvmav_outside_obj) },
    { MP_ROM_QSTR(MP_QSTR_set_key), MP_ROM_PTR(&tvmav_set_key_obj) },
    { MP_ROM_QSTR(MP_QSTR_finish), MP_ROM_PTR(&tvmav_finish_obj) },
    { MP_ROM_QSTR(MP_QSTR_frame_len), MP_ROM_PTR(&tvmav_frame_len_obj) },
    { MP_ROM_QSTR(MP_QSTR_accept), MP_ROM_PTR(&tvmav_accept_obj) },
    { MP_ROM_QSTR(MP_QSTR_take), MP_ROM_PTR(&tvmav_take_obj) },
    { MP_ROM_QSTR(MP_QSTR_drain), MP_ROM_PTR(&tvmav_drain_obj) },
    { MP_ROM_QSTR(MP_QSTR_frame), MP_ROM_PTR(&tvmav_frame_obj) },
    { MP_ROM_QSTR(MP_QSTR_seek), MP_ROM_PTR(&tvmav_seek_obj) },
    { MP_ROM_QSTR(MP_QSTR_push), MP_ROM_PTR(&tvmav_push_obj) },
    { MP_ROM_QSTR(MP_QSTR_pop), MP_ROM_PTR(&tvmav_pop_obj) },
    { MP_ROM_QSTR(MP_QSTR_send_n), MP_ROM_PTR(&tvmav_send_n_obj) },
    { MP_ROM_QSTR(MP_QSTR_STATE_LEN), MP_ROM_INT(STATE_LEN) },
    { MP_ROM_QSTR(MP_QSTR_OK_SIGNED), MP_ROM_INT(OK_SIGNED) },
    { MP_ROM_QSTR(MP_QSTR_OK_UNSIGNED), MP_ROM_INT(OK_UNSIGNED) },
    { MP_ROM_QSTR(MP_QSTR_BAD_CRC), MP_ROM_INT(BAD_CRC) },
    { MP_ROM_QSTR(MP_QSTR_BAD_SIGNATURE), MP_ROM_INT(BAD_SIGNATURE) },
    { MP_ROM_QSTR(MP_QSTR_REPLAY), MP_ROM_INT(REPLAY) },
    { MP_ROM_QSTR(MP_QSTR_NO_KEY), MP_ROM_INT(NO_KEY) },
    { MP_ROM_QSTR(MP_QSTR_NOT_FRAME), MP_ROM_INT(NOT_FRAME) },
    { MP_ROM_QSTR(MP_QSTR_UNSIGNED), MP_ROM_INT(UNSIGNED) },
    { MP_ROM_QSTR(MP_QSTR_MISMATCH), MP_ROM_INT(MISMATCH) },
    { MP_ROM_QSTR(MP_QSTR_FIFO_FULL), MP_ROM_INT(FIFO_FULL) },
    { MP_ROM_QSTR(MP_QSTR_FIFO_NONFINITE), MP_ROM_INT(FIFO_NONFINITE) },
    { MP_ROM_QSTR(MP_QSTR_FIFO_EMPTY), MP_ROM_INT(FIFO_EMPTY) },
    { MP_ROM_QSTR(MP_QSTR_FIFO_OUTSIDE), MP_ROM_INT(FIFO_OUTSIDE) },
    { MP_ROM_QSTR(MP_QSTR_PRODUCT), MP_ROM_INT(PRODUCT) },
};
static MP_DEFINE_CONST_DICT(tvmav_module_globals, tvmav_module_globals_table);

const mp_obj_module_t tvmav_user_cmodule = {
    .base = { &mp_type_module },
    .globals = (mp_obj_dict_t *)&tvmav_module_globals,
};

MP_REGISTER_MODULE(MP_QSTR_tvmav, tvmav_user_cmodule);
